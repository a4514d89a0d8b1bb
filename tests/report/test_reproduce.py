"""casmm.report.reproduce: the run cache (casmm.store.ArrayCache) and the atomic report files."""

import hashlib

import numpy as np
import pytest

from casmm.control import RobustController
from casmm.loop import ClosedLoop
from casmm.report.plots import save_paper_figures
from casmm.report.reproduce import _csv_text, run_cached, run_key
from casmm.scenario import Scenario


@pytest.fixture(scope="module")
def loop():
    return ClosedLoop(RobustController(), Scenario.paper(1))


def test_run_key_is_the_hand_written_caches_key(loop):
    """Same key material as before the store existed: sha256 of serialize() then the sorted inputs."""
    inp = loop.inputs()
    h = hashlib.sha256(loop.horizon.serialize().encode())
    for k in sorted(inp):
        h.update(np.ascontiguousarray(inp[k], dtype=float).tobytes())
    assert run_key(loop) == h.hexdigest()[:20]


def test_cached_run_is_bit_identical_and_an_old_file_layout_is_recomputed(loop, tmp_path, monkeypatch):
    key = run_key(loop)
    old = tmp_path / f"{key}.npz"
    np.savez(old, x=np.zeros(3), dt=1.0, wall_s=0.0, provenance="{}")  # the layout before ArrayCache: no meta
    fresh = run_cached(loop, "vm", tmp_path)  # not served from the old file
    assert fresh.x.shape != (3,)
    monkeypatch.setattr(loop, "run", lambda *a, **k: pytest.fail("served from the cache, not re-run"))
    again = run_cached(loop, "vm", tmp_path)
    for name in ("tau", "X_T", "lambda_h"):
        assert np.array_equal(getattr(again, name), getattr(fresh, name))
    assert np.array_equal(again.x, fresh.x) and again.dt == fresh.dt and again.wall_s == fresh.wall_s
    assert again.metrics() == fresh.metrics()
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{key}.npz"]  # no temporary left behind


def test_table6_csv_text_keeps_the_csv_line_ends():
    text = _csv_text([{"controller": "robust", "condition": 1, "rmse_x": 0.019745949869960047}])
    assert text == "controller,condition,rmse_x\r\nrobust,1,0.019745949869960047\r\n"


def test_run_cache_hits_and_keys_on_inputs(tmp_path, monkeypatch):
    loop = ClosedLoop(RobustController(), Scenario.paper(1))
    a = run_cached(loop, "vm", tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    calls = []
    monkeypatch.setattr(loop, "run", lambda *a, **k: calls.append(1))
    b = run_cached(loop, "vm", tmp_path)             # served from the cache, loop.run not called
    assert not calls
    np.testing.assert_array_equal(a.tau, b.tau)
    assert b.metrics()["rmse_x"] == a.metrics()["rmse_x"]
    loop2 = ClosedLoop(RobustController(), Scenario.paper(2))   # other inputs -> other entry
    run_cached(loop2, "vm", tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_paper_figures_are_written(tmp_path):
    runs = {}
    for cond in (1, 2):
        runs[("robust", cond)] = ClosedLoop(RobustController(), Scenario.paper(cond)).run()
    paths = save_paper_figures(runs, tmp_path)
    assert [p.name for p in paths] == ["fig3_tracking.png", "fig4_constraints.png", "fig5_inputs.png",
                                       "fig6_left_wheel.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
