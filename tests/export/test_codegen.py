"""The C export: the generated library against the Python/CasADi Functions, build hygiene, errors.

Everything runs through the built harness (the exported static library
linked into a C program, fed with text files written with ``%.17g``, an
exact round trip), never through ``casadi.external``. C and VM evaluate the
same operation sequence in IEEE double; with ``-std=c99`` gcc and clang do
not contract ``a*b+c`` into FMA, and both use the same libm, so the results
are expected to agree to the last bit. REL_TOL = 1e-12 leaves room for a libm
or instruction-selection difference of a few ulp amplified by the condition
of the RK4 step (~1e3 for the stiffest random states).

One export (robust controller, task plant, condition 1) is built once per
module and shared; the whole file takes ~30 s.
"""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from casmm.cli import main
from casmm.compiled import compiler_available
from casmm.control import RobustController
from casmm.control.function import controller_step_function
from casmm.control.gains import Gains
from casmm.export import C_WARN_FLAGS, ExportError, export, function_sha256, read_rows, write_rows
from casmm.loop import LOOP_OUTPUTS, ClosedLoop, SampledLoop, plant_step_function, result_from_arrays
from casmm.params import PARAM_NAMES, RobotParams
from casmm.scenario import Scenario
from tests.helpers import SEED, random_states

REL_TOL = 1e-12
N_RANDOM = 1000

#: ZOH at 1 kHz with the e0 Euler rule vs the continuous-time ClosedLoop (torque re-evaluated at every
#: RK4 stage): an O(dt) difference. Measured: RMSE within 1.1 %, torque variation within 3.3 %, TEC 0.7 %.
ZOH_RMSE_TOL = 0.03
ZOH_TV_TOL = 0.06

pytestmark = [
    pytest.mark.codegen,
    pytest.mark.skipif(not compiler_available() or shutil.which("make") is None,
                       reason="no C compiler or make: the C export is not built (casmm.compiled.compiler_available)"),
]


def _run(cmd, cwd=None, check=True):
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The default export, built with gcc (or cc); the build output must be empty (no warning)."""
    out = tmp_path_factory.mktemp("export") / "robust-task"
    res = export(out, controller="robust", plant="task", scenario=Scenario.paper(1))
    cc = "gcc" if shutil.which("gcc") else "cc"
    build = _run(["make", "-s", f"CC={cc}"], cwd=out)
    return {"path": out, "manifest": res.manifest, "harness": out / "build" / "harness",
            "build_output": build.stdout + build.stderr}


@pytest.fixture(scope="module")
def loop():
    return SampledLoop(RobustController(), Scenario.paper(1))


def _harness_eval(exported, func, rows, tmp_path):
    inp, out = tmp_path / f"{func}.in", tmp_path / f"{func}.out"
    write_rows(inp, rows)
    proc = _run([exported["harness"], "eval", func, inp, out])
    return proc.stdout, out


def _vm_rows(f, rows):
    """Evaluate Function f (CasADi VM) row by row through f.map; outputs concatenated per row."""
    cuts = np.cumsum([0] + [f.nnz_in(i) for i in range(f.n_in())])
    outs = f.map(rows.shape[0])(*[rows[:, cuts[i]:cuts[i + 1]].T for i in range(f.n_in())])
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    return [np.asarray(o).T for o in outs]


def _split_out(f, flat):
    cuts = np.cumsum([0] + [f.nnz_out(i) for i in range(f.n_out())])
    return [flat[:, cuts[i]:cuts[i + 1]] for i in range(f.n_out())]


def _rel(a, b):
    """max over rows of ||a - b||_inf / ||b||_inf (per output vector), 0/0 = 0."""
    num = np.abs(a - b).max(axis=1)
    den = np.abs(b).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(num == 0, 0.0, num / den)
    return float(np.nanmax(np.where(np.isfinite(r), r, np.inf))) if r.size else 0.0


def _random_controller_rows(rng, n, n_g, gains):
    states = random_states(rng, n)
    p0 = RobotParams.paper().vector()
    rows = []
    for q, nu in states:
        rows.append(np.r_[q, nu, rng.uniform(-1, 2), rng.uniform(0, 13), rng.uniform(1e-4, 5e-3),
                          rng.uniform(-0.5, 0.5, 3), gains * rng.uniform(0.5, 2, n_g), p0 * rng.uniform(0.9, 1.1)])
    return np.array(rows)


def _random_plant_rows(rng, n):
    states = random_states(rng, n)
    p0 = RobotParams.paper().vector()
    rows = []
    for i, (q, _) in enumerate(states):
        # every 10th row straddles T1 = 3 s from free motion: exercises the onset projection
        onset = i % 10 == 0
        t = rng.uniform(2.998, 3.0) if onset else rng.uniform(0, 12)
        flag = 0.0 if onset else float(rng.integers(0, 2))
        x = np.r_[q, rng.uniform(-3, 3, 2), rng.uniform(-1, 1, 3), flag]
        rows.append(np.r_[x, rng.uniform(-50, 50, 4), t, rng.uniform(5e-4, 2e-3), p0 * rng.uniform(0.9, 1.1),
                          rng.uniform(0, 8, 2), 0.0, 0.0])
    return np.array(rows)


# ------------------------------------------------------------------------------------- build hygiene

def test_build_is_warning_free_with_the_issue_flags(exported):
    assert exported["build_output"] == ""
    makefile = (exported["path"] / "Makefile").read_text()
    assert " ".join(C_WARN_FLAGS) in makefile
    assert exported["harness"].is_file() and (exported["path"] / "build" / "libcasmm_export.a").is_file()


@pytest.mark.skipif(shutil.which("clang") is None, reason="clang not installed (gcc build is checked)")
def test_build_is_warning_free_with_clang(exported):
    proc = _run(["make", "-s", "CC=clang", "BUILD=build-clang"], cwd=exported["path"])
    assert proc.stdout + proc.stderr == ""


def test_generated_file_raises_no_warning_but_unused_parameter(exported, tmp_path):
    """The wrapper silences -Wunused-parameter around casmm_gen.c; nothing else may hide there."""
    cc = "gcc" if shutil.which("gcc") else "cc"
    proc = _run([cc, *C_WARN_FLAGS, "-Wno-unused-parameter", "-O2", "-c", "casmm_gen.c",
                 "-o", str(tmp_path / "gen.o")], cwd=exported["path"])
    assert proc.stdout + proc.stderr == ""


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm not installed")
def test_library_has_no_mutable_global_state(exported):
    """No writable data symbols (bss/data/common) in the library: the code is reentrant."""
    proc = _run(["nm", str(exported["path"] / "build" / "libcasmm_export.a")])
    writable = [ln for ln in proc.stdout.splitlines() if re.match(r"^[0-9a-f ]+ [bBdDcCgGsS] ", ln)]
    assert writable == []
    src = (exported["path"] / "casmm_gen.c").read_text()
    assert "malloc" not in src and "calloc" not in src


def test_two_instances_interleaved_equal_solo_runs(exported):
    proc = _run([exported["harness"], "twins", exported["path"] / "data" / "loop.in"])
    assert "identical to solo runs (instances differ: yes)" in proc.stdout


# ------------------------------------------------------------------------------------- equality

@pytest.mark.parametrize("func", ["ctrl_step", "controller"])
def test_controller_step_equals_python_on_random_inputs(exported, tmp_path, func):
    ctrl = RobustController()
    f = controller_step_function(ctrl, Scenario.paper(1))
    rows = _random_controller_rows(np.random.default_rng(SEED), N_RANDOM, ctrl.n_g, ctrl.gain_vector())
    stdout, out = _harness_eval(exported, func, rows, tmp_path)
    assert f"rows={N_RANDOM}" in stdout
    c_out = _split_out(f, read_rows(out, sum(f.nnz_out(i) for i in range(f.n_out()))))
    for name, a, b in zip(["tau", "e0_next", "lambda_c"], c_out, _vm_rows(f, rows)):
        assert _rel(a, b) <= REL_TOL, name


def test_plant_step_equals_python_on_random_inputs(exported, tmp_path):
    f = plant_step_function("task", Scenario.paper(1))
    rows = _random_plant_rows(np.random.default_rng(SEED + 1), N_RANDOM)
    _, out = _harness_eval(exported, "plant_step", rows, tmp_path)
    c_out = _split_out(f, read_rows(out, sum(f.nnz_out(i) for i in range(f.n_out()))))
    vm = _vm_rows(f, rows)
    for name, a, b in zip(["x_next", "lambda_h", "gap", "gap_rate"], c_out, vm):
        assert _rel(a, b) <= REL_TOL, name
    onset = rows[:, 10] == 0
    assert (vm[0][onset, 10] == 1).sum() > 50  # the projection branch really ran


def test_closed_loop_step_equals_python_on_random_inputs(exported, loop, tmp_path):
    rng = np.random.default_rng(SEED + 2)
    plant_rows = _random_plant_rows(rng, 200)
    inp = loop.inputs()
    rows = np.hstack([plant_rows[:, 0:11], rng.uniform(-0.1, 0.1, (200, 3)), plant_rows[:, 15:16],
                      np.full((200, 1), 1e-3), np.tile(inp["g"], (200, 1)), np.tile(inp["p_ctrl"], (200, 1)),
                      plant_rows[:, 17:17 + 25], plant_rows[:, 42:46]])
    _, out = _harness_eval(exported, "loop_step", rows, tmp_path)
    c_out = _split_out(loop.step, read_rows(out, loop.n_x + loop.n_y))
    for a, b in zip(c_out, _vm_rows(loop.step, rows)):
        assert _rel(a, b) <= REL_TOL


def test_closed_loop_reproduces_the_python_simulation(exported, loop, tmp_path):
    """C closed loop == the same sampled loop in Python; both within the ZOH error of ClosedLoop."""
    data = exported["path"] / "data"
    out = tmp_path / "loop.out"
    proc = _run([exported["harness"], "loop", data / "loop.in", out, "--expect", data / "loop.expected",
                 "--rtol", "1e-12"])
    assert "steps=12000" in proc.stdout
    flat = read_rows(out, loop.n_x + loop.n_y)
    c = result_from_arrays(flat[:, :loop.n_x], flat[:, loop.n_x:], loop.dt).metrics()
    py = loop.run().metrics()
    for k, v in exported["manifest"]["closed_loop"]["reference_metrics_python"].items():
        assert c[k] == pytest.approx(v, rel=1e-9, abs=1e-15), k
        assert py[k] == pytest.approx(v, rel=1e-9, abs=1e-15), k
    cont = ClosedLoop(RobustController(), Scenario.paper(1)).run().metrics()
    for k in ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "max_force_err"):
        assert c[k] == pytest.approx(cont[k], rel=ZOH_RMSE_TOL), k
    for k in ("tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2", "tec"):
        assert c[k] == pytest.approx(cont[k], rel=ZOH_TV_TOL), k
    assert c["max_force_err"] < 0.017  # the paper's bound survives 1 kHz ZOH with the exact force loop


def test_make_check_passes(exported):
    proc = _run(["make", "-s", "check"], cwd=exported["path"])
    assert proc.stdout.count("max_rel_err=0 ") + proc.stdout.count("max_rel_err=") >= 3


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_harness_is_valgrind_clean(exported, tmp_path):
    data = exported["path"] / "data"
    ctrl_rows = read_rows(data / "ctrl_step.in", 5 + 4 + 3 + 3 + 10 + 25)[:100]
    write_rows(tmp_path / "c.in", ctrl_rows)
    loop_row = read_rows(data / "loop.in", 3 + 14 + 10 + 50 + 4)[0]
    loop_row[0:2] = (300, 2.9)  # 0.3 s across the contact onset at T1 = 3 s
    write_rows(tmp_path / "l.in", loop_row)
    vg = ["valgrind", "--error-exitcode=9", "--leak-check=full", "--errors-for-leak-kinds=all"]
    for args in (["eval", "controller", tmp_path / "c.in", tmp_path / "c.out"],
                 ["eval", "plant_step", data / "plant_step.in", tmp_path / "p.out"],
                 ["loop", tmp_path / "l.in", tmp_path / "l.out"]):
        proc = _run([*vg, exported["harness"], *args])
        assert "ERROR SUMMARY: 0 errors" in proc.stderr
        assert "All heap blocks were freed -- no leaks are possible" in proc.stderr


# ------------------------------------------------------------------------------------- manifest

def test_manifest_traces_the_build(exported, loop):
    m = json.loads((exported["path"] / "casmm_export.json").read_text())
    assert m == json.loads(json.dumps(exported["manifest"], default=str))
    assert m["functions"]["casmm_ctrl_step"]["sha256_serialized"] == function_sha256(loop.ctrl)
    assert m["functions"]["casmm_loop_step"]["sha256_serialized"] == function_sha256(loop.step)
    assert m["controller"]["gains"] == RobustController().gains.to_dict()
    assert m["params"]["names"] == list(PARAM_NAMES)
    assert m["scenario"]["name"] == "paper-1" and m["build"]["warn_flags"] == list(C_WARN_FLAGS)
    import hashlib
    for name, digest in m["files_sha256"].items():
        assert hashlib.sha256((exported["path"] / name).read_bytes()).hexdigest() == digest, name
    info = _run([exported["harness"], "info"]).stdout
    assert f"NX={loop.n_x} NY={loop.n_y}" in info
    assert sum(s for _, s in LOOP_OUTPUTS) == loop.n_y


# ------------------------------------------------------------------------------------- errors

def _assert_one_line(capsys, match):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err, err


def test_unknown_controller_is_one_line_error(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path / "x"), "--controller", "pid"]) == 2
    _assert_one_line(capsys, "invalid choice: 'pid'")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ExportError, match="controller: expected one of"):
        export(tmp_path / "x", controller="pid")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_folder_is_one_line_error(capsys):
    # /proc refuses new entries even to root, unlike a chmod-ed temp folder
    assert main(["export", "--out", "/proc/casmm-export"]) == 2
    _assert_one_line(capsys, "not writable")


def test_gains_file_with_wrong_shape_is_one_line_error(tmp_path, capsys):
    g = tmp_path / "g.json"
    g.write_text(json.dumps({"gains": {"k": [1, 2], "alpha1": 1, "alpha2": 1, "K_lambda": 1}}))
    assert main(["export", "--out", str(tmp_path / "x"), "--gains", str(g)]) == 2
    _assert_one_line(capsys, "Gains.k: expected a scalar, 3 diagonal entries")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.json"]


def test_bad_steps_is_one_line_error(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path / "x"), "--steps", "0"]) == 2
    _assert_one_line(capsys, "--steps")


def test_failed_build_leaves_nothing_behind(tmp_path):
    """A failure after files were written (here the build, with a compiler that fails) leaves no folder."""
    with pytest.raises(ExportError, match="build failed"):
        export(tmp_path / "x", controller="model-based", reference=False, build=True, compiler="false")
    assert list(tmp_path.iterdir()) == []


def test_foreign_folder_is_not_replaced(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ExportError, match="not a casmm export"):
        export(out, controller="model-based", reference=False)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_bad_export_options_name_the_option():
    """A bad loop setting given to export is an ExportError (the CLI's one line), naming the option."""
    with pytest.raises(ExportError, match="plant: expected one of"):
        export("/tmp/never-written", plant="rigid")
    with pytest.raises(ExportError, match="filter_tau: a sensor filter needs delay >= 1"):
        export("/tmp/never-written", filter_tau=0.01, reference=False)
    with pytest.raises(ExportError, match="contact: expected one of"):
        export("/tmp/never-written", contact="soft", reference=False)
    assert not Path("/tmp/never-written").exists()


def test_export_writes_the_contact_word_it_was_given(tmp_path):
    """``rigid`` (the default) and ``scheduled`` build the same Functions; the header says which word."""
    a = export(tmp_path / "a", reference=False)
    b = export(tmp_path / "b", contact="scheduled", reference=False)
    assert a.manifest["functions"] == b.manifest["functions"]
    assert a.manifest["plant"]["contact"] == "rigid" and b.manifest["plant"]["contact"] == "scheduled"
    assert '#define CASMM_CONTACT "rigid"' in (tmp_path / "a" / "casmm_export.h").read_text()


def test_compliant_filtered_export_builds_and_checks(tmp_path):
    """The other code paths of the generator (sensor state, compliant wall) also build clean and match."""
    out = tmp_path / "compliant"
    ship = Gains(k=(48.6, 37.8, 200.0), alpha1=(0.036, 0.036, 3.0), alpha2=(28.0, 71.68, 0.0056), K_lambda=1.1)
    res = export(out, controller="robust", gains=ship, delay=1, filter_tau=0.02, contact="compliant", substeps=2,
                 wall=(1e5, 35.0), steps=3500)
    assert res.manifest["closed_loop"]["reference_metrics_python"]["rmse_x"] < 0.05
    build = _run(["make", "-s"], cwd=out)
    assert build.stdout + build.stderr == ""
    proc = _run(["make", "-s", "check"], cwd=out)
    assert proc.stdout.count("max_rel_err=0 ") == 3, proc.stdout
    assert "identical to solo runs" in proc.stdout


def test_unstable_reference_is_reported_not_fatal(tmp_path):
    """Paper gains with a one-sample force delay diverge (K_lambda = 12250 > 1): the export still
    succeeds, the manifest says when, and data/ holds the samples before."""
    res = export(tmp_path / "x", controller="robust", delay=1, steps=3100)
    ref = res.manifest["closed_loop"]["reference_metrics_python"]
    assert 3.0 < ref["diverged_at_s"] < 3.01
    rows = read_rows(tmp_path / "x" / "data" / "loop.expected", 14 + 2 + sum(s for _, s in LOOP_OUTPUTS))
    assert len(rows) == ref["steps_written"] and np.isfinite(rows).all()


def test_rate_that_does_not_divide_the_horizon_is_one_line_error(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path / "x"), "--rate", "7.3"]) == 2
    _assert_one_line(capsys, "must be a whole number of samples")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------- null space

def test_null_space_export_builds_warning_free_and_checks_bit_identical(tmp_path, capsys):
    """`casmm export --plant joint --null-space damp --build`: the term is in the exported law (its gains in g,
    the manifest says so), the build is warning-free and `make check` matches Python to the last bit.
    3.5 s of reference (through the contact onset at 3 s): the 1 kHz sampled loop with the term stays
    stable there on the joint plant."""
    from casmm.control.gains import NullSpaceGains
    from casmm.control.null_space import with_null_space

    out = tmp_path / "ns"
    assert main(["export", "--out", str(out), "--plant", "joint", "--null-space", "damp", "--steps", "3500",
                 "--build"]) == 0
    assert "null-space damp" in capsys.readouterr().out
    m = json.loads((out / "casmm_export.json").read_text())
    sc = Scenario.paper(1)
    ns = NullSpaceGains(psi_d=sc.initial.theta)
    ctrl = with_null_space(RobustController(), "damp", ns)
    assert m["controller"]["null_space"]["mode"] == "damp"
    assert m["controller"]["null_space"]["gains"] == ns.to_dict()
    assert m["controller"]["gain_names"][-3:] == ["k_ns[0]", "k_psi[0]", "psi_d[0]"]
    assert m["controller"]["gain_vector"] == ctrl.gain_vector().tolist()
    loop = SampledLoop(ctrl, sc, plant="joint")
    assert m["functions"]["casmm_ctrl_step"]["sha256_serialized"] == function_sha256(loop.ctrl)
    plain = SampledLoop(RobustController(), sc, plant="joint")
    assert function_sha256(plain.ctrl) != function_sha256(loop.ctrl)
    assert m["closed_loop"]["reference_metrics_python"].get("diverged_at_s") is None
    proc = _run(["make", "-s", "check"], cwd=out)
    assert proc.stdout.count("max_rel_err=0 ") == 3, proc.stdout
    assert "steps=3500" in proc.stdout


def test_export_rebuilds_a_null_space_controller_with_new_gains(tmp_path):
    """A NullSpaceController given with base gains keeps its mode and term gains (its constructor takes a
    controller, so `type(controller)(gains)` cannot rebuild it); adding the term twice is refused."""
    from casmm.control.gains import NullSpaceGains
    from casmm.control.null_space import with_null_space

    ns = NullSpaceGains(k_ns=2.0)
    ctrl = with_null_space(RobustController(), "heading", ns)
    res = export(tmp_path / "x", controller=ctrl, gains=Gains(k=10), reference=False)
    c = res.manifest["controller"]
    assert c["class"] == "NullSpaceController" and c["null_space"]["mode"] == "heading"
    assert c["gains"]["k"] == [10.0, 10.0, 10.0] and c["gains"]["k_ns"] == [2.0]
    assert export(tmp_path / "y", reference=False).manifest["controller"]["null_space"] == {"mode": "off",
                                                                                            "gains": None}
    with pytest.raises(ExportError, match="already has the null-space term"):
        export(tmp_path / "z", controller=ctrl, null_space="damp", reference=False)
    with pytest.raises(ExportError, match="null_space: expected one of"):
        export(tmp_path / "z", null_space="spin", reference=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x", "y"]
