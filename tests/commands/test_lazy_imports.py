"""The command line starts light (issue 28: ``--version``, ``--help`` and argument errors in <= 0.1 s).

Speed is not asserted (a timing test fails on a loaded machine and passes on a slow import); what is
asserted is its cause: which modules a fresh interpreter holds after building the parser and answering
``--version``, a ``--help`` or an argument error. The light copies the parser shows (preset names,
executors, default gains, the paper's condition names) are checked against their sources here. Also
``simulate --backend auto``, the default: compiled with a compiler, else the VM and a note.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from casmm.cli import COMMANDS, command_name, main
from casmm.commands import simulate as simulate_cmd
from casmm.commands import sweep as sweep_cmd
from casmm.commands._common import (NULL_SPACE_DEFAULTS, PAPER_CONDITION_NAMES, check_preset_condition,
                                    scenario_for_condition)
from casmm.errors import CliError, CompileError

#: Third-party packages none of the light paths may import (each costs 0.05-1 s to import).
HEAVY_PACKAGES = ("casadi", "numpy", "scipy", "matplotlib", "cvxpy", "pandas", "pyarrow", "dask", "distributed",
                  "mujoco", "flint", "sympy", "platformdirs")
#: The casmm modules a light path may import: the CLI, the command modules, and the base modules
#: that import nothing heavy.
LIGHT_CASMM = ("casmm", "casmm.cli", "casmm.errors", "casmm.modes", "casmm._documents")

#: (argv, exit status, a piece of what it prints): every answer that must come before any work.
LIGHT_CALLS = [
    (["--version"], 0, "casmm "),
    (["--help"], 0, "usage: casmm"),
    *[([command_name(m), "--help"], 0, f"usage: casmm {command_name(m)}") for m in COMMANDS],
    (["nosuchcommand"], 2, "invalid choice: 'nosuchcommand'"),
    (["simulate", "--plant", "rigid"], 2, "invalid choice: 'rigid'"),
    (["simulate", "--substeps", "0"], 2, "argument --substeps: expected an integer in [1, 100], got '0'"),
    (["simulate", "--condition", "x"], 2, "--condition x: expected 0, 1..2 or a name of ['paper-1', 'paper-2']"),
    (["simulate", "--condition", "3"], 2, "--condition 3: 3 is not one of the design's conditions 1..2"),
    (["engine", "--condition", "paper-3"], 2, "--condition paper-3: expected 0, 1..2 or a name of"),
    (["export", "--condition", "9", "--out", "unused"], 2, "--condition 9: 9 is not one of the design's"),
    (["sweep"], 2, "the following arguments are required: SPEC, --out"),
    (["tune", "--objective", "nope"], 2, "invalid choice: 'nope'"),
]

#: Runs in a fresh interpreter: build the parser, then answer each call, recording after each the
#: heavy packages and the casmm modules outside LIGHT_CASMM that are loaded.
_PROBE = """
import contextlib, io, json, sys
import casmm.cli
casmm.cli.build_parser()
heavy, light = json.loads(sys.argv[1]), tuple(json.loads(sys.argv[2]))
report = []
for argv in json.loads(sys.argv[3]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = casmm.cli.main(argv)
    loaded = sorted({m.split(".")[0] for m in sys.modules} & set(heavy))
    loaded += sorted(m for m in sys.modules if m.startswith("casmm.") and m not in light
                     and not m.startswith("casmm.commands"))
    report.append({"argv": argv, "status": status, "text": out.getvalue() + err.getvalue(), "loaded": loaded})
print(json.dumps(report))
"""


@pytest.fixture(scope="module")
def probe():
    """What :data:`_PROBE` saw for every call of :data:`LIGHT_CALLS`, by argv."""
    r = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(HEAVY_PACKAGES), json.dumps(LIGHT_CASMM),
                        json.dumps([argv for argv, _, _ in LIGHT_CALLS])],
                       capture_output=True, text=True, timeout=120, check=True)
    return {tuple(row["argv"]): row for row in json.loads(r.stdout)}


@pytest.mark.parametrize("argv,status,text", [pytest.param(*c, id=" ".join(c[0])) for c in LIGHT_CALLS])
def test_light_answers_import_nothing_heavy(probe, argv, status, text):
    row = probe[tuple(argv)]
    assert row["loaded"] == [], f"casmm {' '.join(argv)} imported {row['loaded']}"
    assert row["status"] == status and text in row["text"]


def test_version_prints_the_version(probe):
    import casmm

    assert probe[("--version",)]["text"] == f"casmm {casmm.__version__}\n"


def test_package_face_is_imported_on_first_use():
    code = ("import sys, casmm; assert 'casadi' not in sys.modules and 'casmm.loop' not in sys.modules; "
            "from casmm import *; import casmm.loop; "
            "assert ClosedLoop is casmm.loop.ClosedLoop and casmm.simulate is casmm.loop.simulate; "
            "assert set(casmm.__all__) <= set(dir(casmm)); "
            "from casmm import modes; print(modes.__name__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "casmm.modes\n"


def test_package_face_unknown_name_is_an_attribute_error():
    import casmm

    with pytest.raises(AttributeError, match="has no attribute 'NoSuchThing'"):
        casmm.NoSuchThing  # noqa: B018


def test_light_copies_equal_their_sources():
    from casmm.control.gains import NullSpaceGains
    from casmm.design import Design
    from casmm.design.io import DESIGN_PRESETS, resolve_design
    from casmm.sweep.executors import DASK_CONNECT_TIMEOUT_S, EXECUTORS
    from casmm.sweep.spec import PRESETS

    d = NullSpaceGains()
    assert NULL_SPACE_DEFAULTS == {"k_ns": d.k_ns, "k_psi": d.k_psi}
    assert sweep_cmd.PRESET_NAMES == tuple(PRESETS)
    assert sweep_cmd.EXECUTOR_NAMES == tuple(EXECUTORS)
    assert sweep_cmd.DASK_CONNECT_TIMEOUT_S == DASK_CONNECT_TIMEOUT_S
    assert PAPER_CONDITION_NAMES == tuple(c.name for c in Design.paper().conditions)
    # the early check also covers --design paper: the only preset, and the paper design
    assert DESIGN_PRESETS == ("paper",)
    assert tuple(c.name for c in resolve_design("paper").conditions) == PAPER_CONDITION_NAMES


class _Args:
    def __init__(self, condition, design=None):
        self.condition, self.design = condition, design


@pytest.mark.parametrize("condition", ["x", "3", "10", "paper-3", " 4 ", "-1", "1.0", "", "Paper-1"])
def test_early_condition_check_says_what_the_design_says(condition):
    with pytest.raises(CliError) as early:
        check_preset_condition(_Args(condition))
    with pytest.raises(CliError) as late:
        scenario_for_condition(condition)
    assert str(early.value) == str(late.value)


@pytest.mark.parametrize("condition", ["0", "nominal", "1", "2", " 2 ", "paper-1", "paper-2"])
def test_early_condition_check_passes_what_the_design_accepts(condition):
    check_preset_condition(_Args(condition))
    check_preset_condition(_Args(condition, "paper"))
    assert scenario_for_condition(condition) is not None


@pytest.mark.parametrize("condition", ["x", "9", "²"])
def test_early_condition_check_leaves_design_files_and_odd_digits_to_the_reader(condition):
    """A design file has its own conditions; a Unicode digit int() does not read is the reader's to name."""
    check_preset_condition(_Args(condition, "my_design.toml"))
    if condition == "²":
        check_preset_condition(_Args(condition))


def test_backend_default_is_auto():
    from casmm.cli import build_parser

    assert build_parser().parse_args(["simulate"]).backend == "auto"


def test_auto_backend_is_compiled_with_a_compiler(monkeypatch):
    import casmm.compiled

    notes = []
    monkeypatch.setattr(casmm.compiled, "compiler_available", lambda compiler=None: True)
    assert simulate_cmd.resolve_backend("auto", notes.append) == "compiled"
    assert notes == []


def test_auto_backend_falls_back_to_the_vm_and_says_so(monkeypatch):
    import casmm.compiled

    notes = []
    monkeypatch.setattr(casmm.compiled, "compiler_available", lambda compiler=None: False)
    monkeypatch.delenv("CC", raising=False)
    assert simulate_cmd.resolve_backend("auto", notes.append) == "vm"
    assert notes == ["no C compiler found ($CC, cc, gcc, clang): using the CasADi VM"]
    monkeypatch.setenv("CC", "my-cc")   # casmm.compiled tries $CC alone when it is set: the note says that one
    assert simulate_cmd.resolve_backend("auto", notes.append) == "vm"
    assert notes[-1] == "no C compiler found ($CC='my-cc'): using the CasADi VM"


@pytest.mark.parametrize("choice", ["vm", "compiled"])
def test_explicit_backend_is_kept(monkeypatch, choice):
    import casmm.compiled

    def never(compiler=None):
        raise AssertionError("an explicit --backend looks for no compiler")

    monkeypatch.setattr(casmm.compiled, "compiler_available", never)
    assert simulate_cmd.resolve_backend(choice, never) == choice


def _compile_fails(backend):
    if backend == "compiled":
        raise CompileError("gcc failed: out of memory\nmore detail")
    return f"ran on {backend}"


def test_auto_backend_runs_on_the_vm_when_the_compile_fails(capsys):
    assert simulate_cmd._run_on(_compile_fails, "compiled", "auto") == ("ran on vm", "vm")
    assert capsys.readouterr().err == ("casmm simulate: note: compiling failed (gcc failed: out of memory): using "
                                       "the CasADi VM\n")


def test_explicit_compiled_backend_reports_the_compile_error():
    with pytest.raises(CompileError, match="out of memory"):
        simulate_cmd._run_on(_compile_fails, "compiled", "compiled")


class _Result:
    def metrics(self):
        from casmm.loop import METRIC_KEYS, SELF_MOTION_KEYS

        return {k: 0.0 for k in (*METRIC_KEYS, *SELF_MOTION_KEYS)}


@pytest.fixture
def backends_used(monkeypatch):
    """The backends ``casmm simulate`` asks its closed loop for (the loop itself is a stand-in: which backend
    it is asked for is the point here, not its numbers, which tests/test_cli.py checks)."""
    import casmm.loop

    used = []

    class Loop:
        def __init__(self, *a, **k):
            pass

        def run(self, backend):
            used.append(backend)
            return _Result()

    monkeypatch.setattr(casmm.loop, "ClosedLoop", Loop)
    monkeypatch.delenv("CC", raising=False)
    return used


@pytest.mark.parametrize("found,backend", [(False, "vm"), (True, "compiled")])
def test_simulate_says_the_backend_it_used(monkeypatch, capsys, backends_used, found, backend):
    import casmm.compiled

    monkeypatch.setattr(casmm.compiled, "compiler_available", lambda compiler=None: found)
    note = "casmm simulate: note: no C compiler found ($CC, cc, gcc, clang): using the CasADi VM\n" if not found else ""
    assert main(["simulate", "--condition", "0"]) == 0
    out, err = capsys.readouterr()
    assert f"continuous loop, task plant, backend {backend}, scenario nominal" in out and err == note
    assert main(["simulate", "--condition", "0", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["run"]["backend"] == backend and err == note
    assert main(["simulate", "--condition", "0", "--backend", "vm", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["run"]["backend"] == "vm" and err == ""
    assert backends_used == [backend, backend, "vm"]
