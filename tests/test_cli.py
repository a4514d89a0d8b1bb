"""The casmm command line: output and one-line errors."""

import json
import subprocess
import sys

import pytest

from casmm import __version__
from casmm.cli import main
from casmm.compiled import compiler_available
from casmm.control.gains import Gains
from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS


def test_report_prints_readings_and_tip(capsys):
    assert main(["report"]) == 0
    out = capsys.readouterr().out
    assert "tip height" in out and "Theta sign" in out
    assert "-1.85001  0.84999  0.85" in out


def test_simulate_json_has_the_contract_keys(capsys):
    assert main(["simulate", "--controller", "robust", "--condition", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert (data.pop("schema"), data.pop("casmm_version")) == ("casmm-simulate-1", __version__)
    run = data.pop("run")     # what produced the numbers (docs/cli.md, "JSON")
    assert list(data) == list(METRIC_KEYS) + list(SELF_MOTION_KEYS)   # today's keys in their order, then the new
    # the default --backend auto: compiled where a compiler is found (tests/commands/test_lazy_imports.py: the VM else)
    backend = "compiled" if compiler_available() else "vm"
    assert run["design"]["name"] == "paper" and run["scenario"]["name"] == "paper-1" and run["backend"] == backend
    assert run["gains"] == Gains.paper().to_dict() and run["n_steps"] == 12000 and run["loop"] == "continuous"
    assert data["max_force_err"] < 0.017
    # the paper's plant (14) has no null space: the joint rates never leave the row space of J_jt (round-off)
    assert data["max_null_speed"] < 1e-10 and 3.0 < data["heading_range"] < 3.5


@pytest.mark.parametrize("argv,match", [
    (["simulate", "--controller", "pid"], "invalid choice: 'pid'"),
    (["simulate", "--condition", "3"], "--condition 3: 3 is not one of the design's conditions 1..2"),
    (["simulate", "--plant", "rigid"], "invalid choice: 'rigid'"),
    (["simulate", "--gains", "/nonexistent/g.json"], "not found"),
    (["simulate", "--substeps", "0"], "argument --substeps: expected an integer in [1, 100], got '0'"),
    (["simulate", "--null-space", "spin"], "invalid choice: 'spin'"),
    (["simulate", "--k-ns", "2"], "--k-ns: the null-space term is off"),
    (["simulate", "--null-space", "damp", "--k-ns", "-1"], "--k-ns: expected a finite number > 0"),
])
def test_bad_simulate_input_is_one_line_error(argv, match, capsys):
    assert main(argv) == 2      # argparse errors too: main returns the status, never raises SystemExit
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err


def test_gains_file_with_wrong_shape(tmp_path, capsys):
    f = tmp_path / "g.json"
    f.write_text(json.dumps({"gains": {"k": [1, 2], "alpha1": 1, "alpha2": 1, "K_lambda": 1}}))
    assert main(["simulate", "--gains", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Gains.k: expected a scalar, 3 diagonal entries" in err


def test_unwritable_out_folder_is_one_line_error(capsys):
    # /proc refuses new folders even to root, unlike a chmod-ed temp folder
    assert main(["reproduce", "--out", "/proc/casmm-results"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not writable" in err


def test_out_path_that_is_a_file_is_one_line_error(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert main(["reproduce", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err


def test_help_explains_every_option():
    r = subprocess.run([sys.executable, "-m", "casmm", "simulate", "--help"], capture_output=True, text=True,
                       check=True)
    for opt in ("--controller", "--condition", "--plant", "--contact", "--gains", "--json", "--backend",
                "--null-space {off,damp,heading}", "--k-ns", "--k-psi"):
        assert opt in r.stdout
    assert "this option wins over the file" in " ".join(r.stdout.split())


# ---------------------------------------------------------------------------------- null space

#: The self-motion of the paper's law on the joint plant, robust controller, condition 1
#: (results/fidelity.md): the heading sweeps 19.6 rad; the task plant's heading range is 3.38 rad.
TASK_PLANT_HEADING_RANGE = 3.4


def _simulate_json(capsys, *argv):
    assert main(["simulate", "--plant", "joint", "--json", *argv]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data.pop("schema") == "casmm-simulate-1" and data.pop("casmm_version") == __version__
    data.pop("run")
    return data


@pytest.mark.parametrize("mode", ["off", "damp", "heading"])
def test_simulate_null_space_values(mode, capsys):
    """Every mode runs on the joint plant and prints the self-motion keys; damp brings the heading range
    down to the task plant's (simulated; 19.6 rad without the term)."""
    data = _simulate_json(capsys, "--null-space", mode)
    assert list(data) == list(METRIC_KEYS) + list(SELF_MOTION_KEYS)
    if mode == "off":
        assert data["heading_range"] > 15
    if mode == "damp":
        assert data["heading_range"] <= TASK_PLANT_HEADING_RANGE
    if mode != "off":
        assert data["heading_range"] < 10 and data["max_force_err"] < 0.017


def test_simulate_honours_the_gains_files_null_space_section(tmp_path, capsys):
    """A gains file's "null_space" section turns the term on; --null-space off, given explicitly, wins."""
    from casmm.control.gains import Gains, null_space_to_dict

    f = tmp_path / "g.json"
    Gains.paper().to_file(f, null_space=null_space_to_dict("damp"))
    from_file = _simulate_json(capsys, "--gains", str(f))
    explicit = _simulate_json(capsys, "--gains", str(f), "--null-space", "damp")
    assert from_file == {**explicit, "wall_s": from_file["wall_s"]}
    off = _simulate_json(capsys, "--gains", str(f), "--null-space", "off")
    assert off["heading_range"] > 15 > from_file["heading_range"]


def test_module_entry_point():
    r = subprocess.run([sys.executable, "-m", "casmm", "report", "--params", "paper-eq40"],
                       capture_output=True, text=True, check=True)
    assert "eq40" in r.stdout


def test_commands_are_listed_in_help_order():
    from casmm.cli import COMMANDS, build_parser, command_name

    names = [command_name(m) for m in COMMANDS]
    assert names == ["init", "report", "reproduce", "simulate", "sweep", "engine", "export", "verify", "check-certificate",
                     "tune", "bench"]
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert list(sub.choices) == names


@pytest.mark.parametrize("error,status", [("ConfigError", 2), ("DivergenceError", 3), ("EngineDiverged", 3),
                                          ("CompileError", 2), ("CliError", 2)])
def test_any_casmm_error_is_one_line_with_its_exit_status(error, status, monkeypatch, capsys):
    import casmm.commands.report as report_cmd
    import casmm.errors

    def fail(args):
        raise getattr(casmm.errors, error)(f"{error}: what went wrong\nsecond line")

    monkeypatch.setattr(report_cmd, "_run", fail)
    assert main(["report"]) == status
    assert capsys.readouterr().err == f"casmm report: error: {error}: what went wrong\n"


def test_verify_rejects_a_gains_file_of_another_controller(tmp_path, capsys):
    f = tmp_path / "mb.json"
    f.write_text(json.dumps({"controller": "model-based", "gains": {"K_p": 1, "K_v": 2, "K_f": 1}}))
    assert main(["verify", "--gains", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "written for controller 'model-based', not 'robust'" in err


@pytest.mark.parametrize("argv", [["verify", "--gains", "/nonexistent/g.json"],
                                  ["tune", "--start", "/nonexistent/g.json", "--out", "OUT"],
                                  ["export", "--gains", "/nonexistent/g.json", "--out", "OUT"]])
def test_every_gains_option_reads_through_the_one_reader(argv, tmp_path, capsys):
    argv = [str(tmp_path / "o.json") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"casmm {argv[0]}: error: gains file /nonexistent/g.json: not found\n"
