"""`casmm export --design FILE`: the design's robot, scenario, sensor, limits and null space reach the
generated C, the manifest records them, and the C closed loop still equals Python to the last bit; a
gains file's sensor section is used without --design; what cannot be exported is refused or noted
(docs/export.md, "From a design").

One design export (a non-paper robot on a tilted plane, delay 3 + filter, torque limits) is made through
the CLI and built once per module; each export here is ~1-2 s, each build ~2 s.
"""

import contextlib
import io
import json
import shutil
import subprocess

import numpy as np
import pytest

from casmm.cli import main
from casmm.compiled import compiler_available
from casmm.control import RobustController
from casmm.control.gains import Gains
from casmm.design import Design, Sensor, table3_on, write_template
from casmm.export import ExportError, export, read_rows
from casmm.loop import LOOP_OUTPUTS, SampledLoop
from casmm.loop.sampled import ActuatorLimits
from casmm.model.surfaces import TiltedPlane
from casmm.params import RobotParams

STEPS = 200
#: Gains that keep the delayed force loop stable (tests/export/test_codegen.py's compliant export).
SHIP = Gains(k=(48.6, 37.8, 200.0), alpha1=(0.036, 0.036, 3.0), alpha2=(28.0, 71.68, 0.0056), K_lambda=1.1)
#: The reference metrics the manifest keeps (casmm.export.codegen._reference_data).
REF_KEYS = ("rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2", "tec",
            "max_force_err")

needs_c = pytest.mark.skipif(not compiler_available() or shutil.which("make") is None,
                             reason="no C compiler or make: the C export is not built")


def _run(cmd, cwd=None):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, f"{cmd} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


def _design() -> Design:
    robot = RobotParams.paper().replace(m_p=13.741, l_1=0.438, l_2=0.243)
    surface = TiltedPlane((2.0, 0.0, 1.0531), (-1.0, 0.1, 0.2))
    return Design.paper().replace(name="tilted-bot", robot=robot, surface=surface,
                                  trajectory=table3_on(surface, 0.1, 0.2, 0.3),
                                  sensor=Sensor(rate=1000.0, delay=3, filter_tau=0.01),
                                  limits=ActuatorLimits.from_params(robot, (4, 4, 12, 12), 1.0))


def _direct_metrics(design: Design, n_steps: int = STEPS) -> dict:
    """The sampled loop of ``design`` run directly in Python (what the export's reference must equal)."""
    loop = SampledLoop(RobustController(), design.scenario(1), **design.sampled_loop_kwargs())
    res = loop.run(n_steps=n_steps, **design.sampled_run_kwargs())
    return res, res.metrics()


@pytest.fixture(scope="module")
def design_export(tmp_path_factory):
    """The design written as a file (casmm.design.write_template) and exported through the CLI, --json."""
    root = tmp_path_factory.mktemp("design-export")
    design = _design()
    path = write_template(root / "tilted.toml", design)
    out = root / "out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["export", "--design", str(path), "--out", str(out), "--steps", str(STEPS), "--json"]) == 0
    return {"design": design, "file": path, "out": out, "summary": json.loads(buf.getvalue()),
            "manifest": json.loads((out / "casmm_export.json").read_text())}


def test_manifest_records_the_design_sensor_and_limits(design_export):
    d, m = design_export["design"], design_export["manifest"]
    assert m["design"] == {"name": "tilted-bot", "digest": d.digest, "source": f"design file {design_export['file']}"}
    assert m["force_measurement"] == {"delay_samples": 3, "filter_tau": 0.01}
    assert m["limits"]["tau_lim"] == d.limits.tau_lim.tolist() and m["limits"]["tau_max"] == [4.0, 4.0, 12.0, 12.0]
    assert "casmm_closed_loop" in m["limits"]["applied_in"] and "casmm_controller" in m["limits"]["not_applied_in"]
    assert m["params"]["vector"] == d.robot.vector().tolist()
    assert m["scenario"]["surface"] == d.scenario(1).to_dict()["surface"]
    assert m["closed_loop"]["dt"] == 1e-3 and m["closed_loop"]["reference_steps"] == STEPS
    assert m["functions"]["casmm_loop_step"]["outputs"][-1]["name"] == "tau_cmd"  # the clip is in the loop step
    assert m["notes"] == []
    s = design_export["summary"]
    assert s["design"] == m["design"] and s["delay_samples"] == 3 and s["filter_tau"] == 0.01
    assert s["limits"] == m["limits"] and s["notes"] == [] and "casmm_export.json" in s["files"]
    header = (design_export["out"] / "casmm_export.h").read_text()
    assert "#define CASMM_FORCE_DELAY 3 " in header and "#define CASMM_TORQUE_LIMITS 1" in header
    readme = (design_export["out"] / "README.md").read_text()
    assert d.digest in readme and "The clip is in the closed loop only" in readme


def test_reference_equals_a_direct_run_of_the_design_and_not_the_paper_robots(design_export):
    d, ref = design_export["design"], design_export["manifest"]["closed_loop"]["reference_metrics_python"]
    res, direct = _direct_metrics(d)
    assert ref == {k: direct[k] for k in REF_KEYS}  # bit for bit: the same Functions on the same inputs
    _, paper_robot = _direct_metrics(d.replace(robot=RobotParams.paper()))
    assert all(ref[k] != paper_robot[k] for k in ("rmse_x", "rmse_y", "rmse_z", "tec"))
    # the limits bind in this run: some joint sits exactly on its clip
    peak = np.abs(res.tau).max(axis=0)
    assert (peak <= d.limits.tau_lim).all() and (peak == d.limits.tau_lim).any()


@needs_c
@pytest.mark.codegen
def test_design_export_builds_warning_free_and_checks_bit_identical(design_export):
    out = design_export["out"]
    build = _run(["make", "-s"], cwd=out)
    assert build.stdout + build.stderr == ""
    proc = _run(["make", "-s", "check"], cwd=out)
    assert proc.stdout.count("max_rel_err=0 ") == 3, proc.stdout
    assert f"steps={STEPS}" in proc.stdout and "identical to solo runs" in proc.stdout
    info = _run([out / "build" / "harness", "info"]).stdout
    assert "force delay=3 filter_tau=0.01; torque limits: 4 4 12 12 N m" in info
    # the C closed loop's torque respects the limits (it is what `make check` compared with Python)
    n_x = design_export["manifest"]["closed_loop"]["n_x"]
    rows = read_rows(out / "build" / "loop.out", n_x + sum(s for _, s in LOOP_OUTPUTS))
    tau_off = n_x + 1  # y = [t, tau[4], ...]
    tau = rows[:, tau_off:tau_off + 4]
    assert (np.abs(tau) <= design_export["design"].limits.tau_lim).all()


def test_human_summary_prints_the_design_sensor_and_limits(tmp_path, capsys, design_export):
    assert main(["export", "--design", str(design_export["file"]), "--out", str(tmp_path / "x"), "--steps", "20",
                 "--rate", "2000"]) == 0
    out = capsys.readouterr().out
    assert design_export["design"].summary() in out
    assert "exported at 2000 Hz; force sensor: delay 3 sample(s), filter_tau 0.01 s; limits: 4/4/12/12 N m" in out
    assert "note: --rate 2000 overrides the design's rate (1000 Hz)" in out
    m = json.loads((tmp_path / "x" / "casmm_export.json").read_text())
    assert m["closed_loop"]["dt"] == 5e-4 and m["notes"] == ["--rate 2000 overrides the design's rate (1000 Hz)"]


def test_gains_file_sensor_is_used_without_design(tmp_path, capsys):
    """A gains file with a "sensor" section and no --design: its delay, filter and rate are exported (and
    the paper preset's limits, which a sampled sensor can clip); the output says where they came from."""
    g = tmp_path / "g.json"
    SHIP.to_file(g, sensor={"delay": 2, "filter_tau": 0.02, "rate": 2000.0})
    out = tmp_path / "x"
    assert main(["export", "--gains", str(g), "--out", str(out), "--steps", str(STEPS), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["delay_samples"] == 2 and s["filter_tau"] == 0.02 and s["dt"] == 5e-4
    assert any(n.startswith(f"sensor from {g}: 2000 Hz, delay 2, filter_tau 0.02") for n in s["notes"])
    paper = Design.paper()
    assert s["limits"]["tau_lim"] == paper.limits.tau_lim.tolist()
    assert s["design"]["name"] == "paper" and s["design"]["source"] == "preset paper (no --design)"
    m = json.loads((out / "casmm_export.json").read_text())
    assert m["force_measurement"] == {"delay_samples": 2, "filter_tau": 0.02}
    assert "#define CASMM_FORCE_DELAY 2 " in (out / "casmm_export.h").read_text()
    design = paper.replace(sensor=Sensor(rate=2000.0, delay=2, filter_tau=0.02))
    loop = SampledLoop(RobustController(SHIP), design.scenario(1), **design.sampled_loop_kwargs())
    direct = loop.run(n_steps=STEPS).metrics()
    assert m["closed_loop"]["reference_metrics_python"] == {k: direct[k] for k in REF_KEYS}


def test_default_export_is_the_paper_setting_and_says_the_limits_are_left_out(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path / "x"), "--steps", "20", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["delay_samples"] == 0 and s["filter_tau"] is None and s["limits"] is None
    assert s["design"]["digest"] == Design.paper().digest
    assert len(s["notes"]) == 1 and s["notes"][0].startswith("limits not exported")
    h = (tmp_path / "x" / "casmm_export.h").read_text()
    assert "#define CASMM_TORQUE_LIMITS 0" in h and "#define CASMM_LOOP_N_OUT 2" in h


def test_limits_with_the_algebraic_force_loop_are_refused_in_one_line(tmp_path, capsys):
    """delay 0 on the rigid wall cannot clip (SampledLoop refuses it): a design that asks for both is refused,
    never exported without its limits; nothing is written."""
    path = write_template(tmp_path / "d.toml", Design.paper().replace(name="alg"))
    assert main(["export", "--design", str(path), "--out", str(tmp_path / "x"), "--steps", "20"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "torque limits (3/3/10/10 N m) need a force delay >= 1" in err, err
    assert main(["export", "--design", "paper", "--out", str(tmp_path / "x"), "--steps", "20"]) == 2
    assert "--design paper: torque limits" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.toml"]
    with pytest.raises(ExportError, match="limits: torque saturation needs delay >= 1"):
        export(tmp_path / "y", limits=ActuatorLimits(), reference=False)
    # a design without limits exports with the algebraic loop as before
    path = write_template(tmp_path / "ideal.toml", Design.paper().replace(name="ideal", limits=None))
    assert main(["export", "--design", str(path), "--out", str(tmp_path / "z"), "--steps", "20", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["limits"] is None and s["notes"] == [] and s["delay_samples"] == 0


def test_design_null_space_is_exported_and_the_option_overrides_it(tmp_path, capsys):
    path = write_template(tmp_path / "ns.toml", _design().replace(name="ns", null_space="damp"))
    assert main(["export", "--design", str(path), "--out", str(tmp_path / "x"), "--steps", "20", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["null_space"] == "damp" and s["notes"] == []
    assert main(["export", "--design", str(path), "--out", str(tmp_path / "y"), "--steps", "20", "--json",
                 "--null-space", "off"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["null_space"] == "off" and s["notes"] == ["--null-space overrides the design's null space (damp)"]


def test_sensor_noise_is_not_exported_and_the_output_says_so(tmp_path, capsys):
    d = _design().replace(name="noisy", sensor=Sensor(rate=1000.0, delay=3, filter_tau=0.01, noise_std=0.5))
    path = write_template(tmp_path / "noisy.toml", d)
    assert main(["export", "--design", str(path), "--out", str(tmp_path / "x"), "--steps", "20", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert len(s["notes"]) == 1 and s["notes"][0].startswith("sensor noise not exported")
    assert "noise" not in [i["name"] for i in
                           json.loads((tmp_path / "x" / "casmm_export.json").read_text())["functions"][
                               "casmm_loop_step"]["inputs"]]
