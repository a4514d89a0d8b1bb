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


# ------------------------------------------------------------------------------------- null space

def test_null_space_case_adds_the_term_and_leaves_the_paper_cases_alone():
    """Case(null_space="off") builds the loop it always built (same run key, so the cache still serves
    it); a null-space case has its own key and its label says so."""
    from casmm.control.null_space import NullSpaceController
    from casmm.report.reproduce import Case, _loop

    off = Case("robust", 1, "joint")
    assert off.label == "robust/c1/joint/scheduled/rk4x1"
    assert run_key(_loop(off)) == run_key(ClosedLoop(RobustController(), Scenario.paper(1), _loop(off).options))
    ns = Case("robust", 1, "joint", null_space="damp")
    loop = _loop(ns)
    assert ns.label.endswith("/ns-damp") and isinstance(loop.controller, NullSpaceController)
    assert loop.controller.null_space_gains.psi_d == Scenario.paper(1).initial.theta
    assert run_key(loop) != run_key(_loop(off))


def test_null_space_rows_raise_substeps_when_rk4_amplifies_a_mode(tmp_path, monkeypatch):
    """A finite run whose RK4 amplifies a damped mode is not reported: the next sub-step count is tried,
    and the note says why (fidelity.md's null-space rows)."""
    import casmm.report.reproduce as rep

    factors = iter([6.9, 1.0])
    monkeypatch.setattr(rep, "run_cached", lambda loop, backend, cache: "run")
    monkeypatch.setattr(ClosedLoop, "stability", lambda self, res, every=50: {
        "max_rk4_factor": next(factors), "eig": -4295 + 0j, "t": 9.0})
    res, sub, note = rep._run_stable(rep.Case("robust", 2, "joint", null_space="damp"), "vm", tmp_path, print)
    assert (res, sub) == ("run", 2) and note.startswith("RK4 unstable at rk4x1") and "6.9 > 1" in note


def test_self_motion_figure_is_written(tmp_path):
    from casmm.report.plots import SELF_MOTION_LINES, save_self_motion_figure

    t = np.linspace(0, 12, 200)
    headings = {("robust", 1, plant, mode): (t, np.sin(t) * i) for i, (plant, mode) in enumerate(SELF_MOTION_LINES)}
    headings[("model-based", 1, "task", "off")] = (t, np.cos(t))
    path = save_self_motion_figure(headings, tmp_path)
    assert path.name == "fig_self_motion.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert path.stat().st_size > 10_000 and [p.name for p in tmp_path.iterdir()] == ["fig_self_motion.png"]


def test_results_readme_reports_the_null_space_rows():
    """The README's null-space bullet takes its numbers from the summary (and is absent without the rows)."""
    from casmm.report.readme_text import _null_space_bullets

    F = {("robust", 1, "task", "scheduled"): {"heading_range": 3.38, "tec": 73.1},
         ("robust", 1, "joint", "scheduled"): {"heading_range": 19.6, "tec": 181.0, "rmse_f": 6.4e-4}}
    d1 = {"heading_range": 3.387, "tec": 64.8, "rmse_x": 0.0215, "rmse_y": 0.0092, "rmse_z": 0.0078, "rmse_f": 9.2e-5}
    lines = []
    _null_space_bullets(lines.append, F, {("robust", 1, "damp"): d1})
    assert len(lines) == 1 and "from 19.6 to 3.39 rad" in lines[0] and "181 to 65 J" in lines[0]
    lines = []
    _null_space_bullets(lines.append, F, {})
    assert lines == []
