"""casmm.report.reproduce: the run cache (casmm.store.ArrayCache) and the atomic report files."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from casmm.control import RobustController
from casmm.errors import ConfigError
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


def test_caches_live_in_the_cache_root_not_in_the_package(tmp_path, monkeypatch):
    """$CASMM_CACHE_DIR moves every cache; a reproduce-cache write touches nothing under casmm/."""
    import casmm
    from casmm.report import reproduce as rp
    from casmm.store import cache_dir

    pkg = Path(casmm.__file__).resolve().parent

    def snapshot():
        return {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in pkg.rglob("*")
                if p.is_file() and "__pycache__" not in p.parts}

    monkeypatch.setenv("CASMM_CACHE_DIR", str(tmp_path / "root"))
    assert cache_dir("reproduce") == tmp_path / "root" / "reproduce"
    assert rp._default_cache() == tmp_path / "root" / "reproduce"
    before = snapshot()
    loop = ClosedLoop(RobustController(), Scenario.paper(1))
    monkeypatch.setattr(loop, "run", lambda *a, **k: _fake_result(loop))
    run_cached(loop, "vm", rp._default_cache())
    assert [p.name for p in (tmp_path / "root" / "reproduce").iterdir()] == [f"{run_key(loop)}.npz"]
    assert snapshot() == before
    assert not any(str(p).startswith(str(pkg)) for p in (tmp_path / "root").rglob("*"))
    monkeypatch.delenv("CASMM_CACHE_DIR")
    from platformdirs import user_cache_dir

    assert cache_dir("reproduce") == Path(user_cache_dir("casmm", appauthor=False)) / "reproduce"
    assert pkg not in cache_dir("reproduce").resolve().parents
    with pytest.raises(ConfigError, match="cache kind"):
        cache_dir("../x")


def _fake_result(loop):
    from casmm.loop import SimResult

    return SimResult(data={"t": np.zeros(2)}, x=np.zeros((2, 3)), dt=1e-3, provenance={}, wall_s=0.0)


def test_progress_lines_count_and_estimate():
    from casmm.store import Progress

    t = [0.0]
    lines = []
    prog = Progress(4, lines.append, "runs", clock=lambda: t[0])
    t[0] = 2.0
    prog.step("a")
    t[0] = 4.0
    prog.step("b")
    prog.note("writing")
    t[0] = 130.0
    prog.step("c", n=2)
    assert lines == ["[1/4 runs] a (elapsed 2.0 s, ETA 6.0 s)", "[2/4 runs] b (elapsed 4.0 s, ETA 4.0 s)",
                     "writing", "[4/4 runs] c (elapsed 2 min 10 s, done)"]
    quiet = Progress(4, None)
    quiet.step("a")  # silent, still counts
    assert quiet.n == 1


def test_reproduce_reports_progress_per_configuration(tmp_path, monkeypatch):
    """The Table 6 stage reports one [n/N runs] line per configuration through Progress (runs stubbed)."""
    import inspect
    from types import SimpleNamespace

    from casmm.report import reproduce as rp

    monkeypatch.setattr(rp, "_loop", lambda case: SimpleNamespace(stability=lambda res, every: {}))
    monkeypatch.setattr(rp, "run_cached", lambda loop, backend, cache: SimpleNamespace(metrics=lambda: {"rmse_x": 0.1}))
    monkeypatch.setattr(rp, "_initial_torque", lambda loop: np.zeros(4))
    lines = []
    runs, metrics = rp._table6_runs("vm", tmp_path, lambda msg: None, rp.Progress(rp.N_RUNS, lines.append, "runs"))
    assert len(metrics) == 4
    assert [ln.split("]")[0] for ln in lines] == [f"[{n}/{rp.N_RUNS} runs" for n in (1, 2, 3, 4)]
    assert lines[0].split("] ")[1].startswith("robust/c1/task/scheduled/rk4x1 (elapsed ")
    assert inspect.signature(rp.reproduce).parameters["progress"].default is None  # quiet unless asked


def test_conditioning_finds_the_smallest_singular_value_along_a_run():
    """Known answer: a run that passes the straight-up arm (theta_2 = pi/2, J_jt singular) has sigma_min ~ 0 there."""
    from casmm.loop import SimResult
    from casmm.report.reproduce import conditioning

    t = np.linspace(0.0, 1.0, 11)
    q = np.zeros((11, 5))
    q[:, 3] = 0.3
    q[:, 4] = np.r_[np.linspace(0.4, np.pi / 2, 6), np.linspace(np.pi / 2, 0.4, 6)[1:]]  # up and back
    c = conditioning(SimResult(data={"q": q, "t": t}, x=np.zeros((11, 1)), dt=0.1))
    assert c["t"] == 0.5 and c["sigma_min"] < 1e-12
    q[:, 4] = 0.4
    c = conditioning(SimResult(data={"q": q, "t": t}, x=np.zeros((11, 1)), dt=0.1))
    assert c["sigma_min"] > 1e-3 and np.isfinite(c["cond_max"])
