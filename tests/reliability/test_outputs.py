"""Outputs never reach outside the folder a user named (issue 27, "writes").

For every command that writes (init, tune, verify --certificate-out, export, sweep, reproduce,
bench; report, simulate, engine and check-certificate write only to stdout):

* a ``.casmm-write-test`` link inside the output folder (the name the old write probe truncated
  through) and an output *file* that is a link both point at a victim outside the folder; the victim
  is byte-identical afterwards, and the command either refuses with one line (exit 2) or writes
  beside the link;
* an output folder that cannot be written: a path *under a regular file* (``FILE/sub``), which fails
  with ``ENOTDIR`` for root too (root ignores permission bits, so a ``chmod 0o500`` folder would
  prove nothing when the suite runs as root, as it does in CI's container), and an ``--out`` that
  is an existing regular file;
* export's leftovers of a SIGKILL are removed by the next export (only its own pattern, only when
  the owning process is gone), ``export --json`` lists the files written, stdout closed early
  exits 141 quietly, Ctrl-C (also CasADi's ``SystemError`` made of it) exits 130 with no partial
  folder.

Cost: the commands run in-process (``casmm.cli.main``) where they refuse before any work or where
the heavy part is stubbed (reproduce, bench: the write probe and the writer they use are real); the
real exports use ``--steps 10`` (~1 s), the sweeps a 30 ms horizon on the VM, the interrupt and
kill tests real process groups.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from casmm.cli import EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, main, run_reporting_errors

ROOT = Path(__file__).resolve().parents[2]
VICTIM_TEXT = b"precious data outside the folder\n"   # 33 bytes, as in the issue
TINY_SWEEP = {"name": "t", "seed": 1, "n": 2, "chunk": 2, "condition": 1, "horizon": [0.01, 0.02, 0.03],
              "backend": "vm"}


# ------------------------------------------------------------------------------------------ helpers

@pytest.fixture
def victim(tmp_path):
    """A file outside every output folder of the test; ``victim.check()`` asserts it is untouched."""
    outside = tmp_path / "outside"
    outside.mkdir()
    path = outside / "victim.txt"
    path.write_bytes(VICTIM_TEXT)
    assert len(VICTIM_TEXT) == 33

    class Victim:
        def __init__(self):
            self.path, self.folder = path, outside

        def check(self):
            assert path.read_bytes() == VICTIM_TEXT, "the file outside the folder was changed"
            assert sorted(p.name for p in outside.iterdir()) == ["victim.txt"], "something was written outside"

    return Victim()


def link(at: Path, target: Path) -> Path:
    at.parent.mkdir(parents=True, exist_ok=True)
    at.symlink_to(target)
    return at


def run(argv, capsys):
    """``(status, stdout, stderr lines)`` of ``casmm argv`` in this process."""
    status = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return status, cap.out, [ln for ln in cap.err.splitlines() if ln.strip()]


def refused(status, err, *needles):
    """Exit 2 with one error line holding every needle (the option or file, the reason)."""
    assert status == 2, err
    errors = [ln for ln in err if ": error: " in ln]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]


def cli(argv, **kw):
    """``casmm argv`` in a child process."""
    return subprocess.run([sys.executable, "-m", "casmm", *map(str, argv)], cwd=kw.pop("cwd", None),
                          capture_output=True, text=True, timeout=kw.pop("timeout", 120), **kw)


# ------------------------------------------------------------------------------------ the write probe

def test_out_dir_probe_does_not_open_a_planted_link(tmp_path, victim):
    """The issue's case: the probe used to ``write_text("")`` through ``.casmm-write-test`` (33 -> 0 bytes)."""
    from casmm.commands._common import out_dir

    planted = link(tmp_path / "out" / ".casmm-write-test", victim.path)
    assert out_dir(str(tmp_path / "out")) == tmp_path / "out"
    victim.check()
    assert planted.is_symlink() and sorted(p.name for p in planted.parent.iterdir()) == [".casmm-write-test"]


def test_writers_refuse_a_link_and_write_beside_nothing(tmp_path, victim):
    """The writers every command uses: a link as the target is refused; no temporary file stays."""
    from casmm._documents import write_bytes_atomic, write_text_atomic
    from casmm.control.gains import Gains
    from casmm.errors import ConfigError
    from casmm.scenario.sets import ScenarioSet
    from casmm.store import atomic_write_bytes, atomic_write_text

    folder = tmp_path / "out"
    target = link(folder / "f.json", victim.path)
    for write in (lambda: atomic_write_text(target, "x"), lambda: atomic_write_bytes(target, b"x"),
                  lambda: write_text_atomic(target, "x"), lambda: write_bytes_atomic(target, b"x"),
                  lambda: Gains.paper().to_file(target), lambda: ScenarioSet.resolve("ship-train").to_file(target)):
        with pytest.raises(ConfigError, match="is a symbolic link") as exc:
            write()
        assert "\n" not in str(exc.value)
    victim.check()
    assert [p.name for p in folder.iterdir()] == ["f.json"] and target.is_symlink()
    # a real file is replaced whole, with an ordinary mode, and nothing else is left in the folder
    real = write_bytes_atomic(folder / "g.bin", b"\x00\x01")
    assert real.read_bytes() == b"\x00\x01" and sorted(p.name for p in folder.iterdir()) == ["f.json", "g.bin"]


def test_make_subfolder_refuses_a_planted_link(tmp_path, victim):
    from casmm._documents import make_subfolder
    from casmm.errors import ConfigError

    link(tmp_path / "store" / "parts", victim.folder)
    with pytest.raises(ConfigError, match="parts: is a symbolic link"):
        make_subfolder(tmp_path / "store", "parts", "sweep store")
    assert make_subfolder(tmp_path / "store", "new", "sweep store").is_dir()
    victim.check()


# --------------------------------------------------------------------------- every command that writes

def test_init_refuses_a_linked_file(tmp_path, victim, capsys):
    link(tmp_path / "d" / ".casmm-write-test", victim.path)
    target = link(tmp_path / "d" / "robot.toml", victim.path)
    for extra in ([], ["--force"]):
        status, _, err = run(["init", target, *extra], capsys)
        refused(status, err, "robot.toml", "symbolic link")
    victim.check()
    status, _, err = run(["init", tmp_path / "d" / "other.toml"], capsys)   # beside the links: written
    assert status == 0 and (tmp_path / "d" / "other.toml").is_file()
    victim.check()


def test_tune_missing_start_writes_nothing(tmp_path, victim, capsys):
    """The issue's second case: ``--start missing.json`` with a planted probe link destroyed the victim."""
    link(tmp_path / "d" / ".casmm-write-test", victim.path)
    for loop in (["--objective", "bound"], ["--loop", "sampled", "--objective", "tracking"]):
        status, _, err = run(["tune", *loop, "--out", tmp_path / "d" / "g.json", "--start",
                              tmp_path / "missing.json"], capsys)
        refused(status, err, "missing.json", "not found")
        # an input error leaves no folder behind either
        status, _, err = run(["tune", *loop, "--out", tmp_path / "new" / "g.json", "--start",
                              tmp_path / "missing.json"], capsys)
        refused(status, err, "missing.json")
        assert not (tmp_path / "new").exists()
    victim.check()
    assert [p.name for p in (tmp_path / "d").iterdir()] == [".casmm-write-test"]


@pytest.mark.parametrize("loop", [["--objective", "bound"], ["--loop", "sampled", "--objective", "tracking"]])
def test_tune_refuses_a_linked_gains_file_before_work(tmp_path, victim, capsys, loop):
    target = link(tmp_path / "d" / "g.json", victim.path)
    t0 = time.process_time()
    status, _, err = run(["tune", *loop, "--out", target], capsys)
    refused(status, err, "--out", "g.json", "symbolic link")
    assert time.process_time() - t0 < 20, "refused only after the search"   # the search takes minutes
    victim.check()


def test_verify_refuses_a_linked_certificate_before_work(tmp_path, victim, capsys):
    target = link(tmp_path / "d" / "cert.json", victim.path)
    status, _, err = run(["verify", "--certificate-out", target, "--samples", "100", "--no-optimize"], capsys)
    refused(status, err, "--certificate-out", "cert.json", "symbolic link")
    victim.check()


def test_export_replaces_its_folder_never_a_linked_target(tmp_path, victim, capsys):
    out = tmp_path / "e"
    status, _, _ = run(["export", "--out", out, "--steps", "10"], capsys)
    assert status == 0
    # plant links in the earlier export: the probe name, a file the export writes, the manifest's data
    (out / "casmm_export.c").unlink()
    link(out / "casmm_export.c", victim.path)
    link(out / ".casmm-write-test", victim.path)
    link(out / "data" / "loop.in.extra", victim.path)
    status, _, err = run(["export", "--out", out, "--steps", "10"], capsys)
    assert status == 0, err
    victim.check()
    assert not (out / "casmm_export.c").is_symlink() and b"casmm" in (out / "casmm_export.c").read_bytes()
    assert not any(p.is_symlink() for p in out.rglob("*"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".e.")], "temporary folders left"


def test_export_refuses_a_linked_folder_and_a_foreign_one(tmp_path, victim, capsys):
    linked = link(tmp_path / "e", victim.folder)
    status, _, err = run(["export", "--out", linked, "--steps", "10"], capsys)
    refused(status, err, "--out", "symbolic link")
    # a folder that is not an export, with a link named like the manifest: not replaced (it would be deleted)
    foreign = tmp_path / "mine"
    (foreign / "notes.txt").parent.mkdir()
    (foreign / "notes.txt").write_text("mine\n")
    link(foreign / "casmm_export.json", victim.path)
    status, _, err = run(["export", "--out", foreign, "--steps", "10"], capsys)
    refused(status, err, "not a casmm export")
    assert (foreign / "notes.txt").read_text() == "mine\n"
    victim.check()


def _spec(tmp_path) -> Path:
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(TINY_SWEEP))
    return spec


def test_sweep_writes_beside_a_planted_probe_link(tmp_path, victim, capsys):
    out = tmp_path / "st"
    link(out / ".casmm-write-test", victim.path)
    status, _, err = run(["sweep", _spec(tmp_path), "--out", out, "--no-report", "--quiet"], capsys)
    assert status == 0, err
    victim.check()
    assert len(list((out / "parts").glob("*.parquet"))) == 1


@pytest.mark.parametrize("planted", [".lock", "parts"])
def test_sweep_refuses_links_inside_its_store(tmp_path, victim, capsys, planted):
    """``parts`` as a link would take the parts elsewhere and ``--fresh`` would delete the victim's folder."""
    out = tmp_path / "st"
    link(out / planted, victim.path if planted == ".lock" else victim.folder)
    status, _, err = run(["sweep", _spec(tmp_path), "--out", out, "--no-report", "--quiet", "--fresh"], capsys)
    refused(status, err, planted, "symbolic link")
    victim.check()


def test_sweep_report_refuses_linked_report_files(tmp_path, victim, capsys):
    out, dest = tmp_path / "st", tmp_path / "results"
    link(out / "report.md", victim.path)
    status, _, err = run(["sweep", _spec(tmp_path), "--out", out, "--quiet"], capsys)
    refused(status, err, "report.md", "symbolic link")
    link(dest / "sweep.md", victim.path)
    (out / "report.md").unlink()
    status, _, err = run(["sweep", _spec(tmp_path), "--out", out, "--quiet", "--report-to", dest], capsys)
    refused(status, err, "sweep.md", "symbolic link")
    victim.check()
    assert (out / "report.md").is_file() and not (out / "report.md").is_symlink()   # written beside


@pytest.mark.parametrize("command", ["reproduce", "bench"])
def test_reproduce_and_bench_probe_and_write_safely(tmp_path, victim, capsys, monkeypatch, command):
    """The real probe and the real writer; the hours of runs stubbed (their files all go through
    ``casmm.store.atomic_write_*``: :func:`test_no_raw_writes_outside_the_writers`)."""
    import casmm.report.bench as bench_mod
    import casmm.report.reproduce as repro_mod
    from casmm.store import atomic_write_text

    name = "table6.md" if command == "reproduce" else "benchmarks.md"

    def fake_reproduce(out, backend=None, log=print, progress=None):
        atomic_write_text(Path(out) / name, "| a |\n")
        return {"backend": "vm", "metrics": {}, "wall_s": 0.0}

    def fake_bench(out_dir, repeats=5, log=print, **options):
        return atomic_write_text(Path(out_dir) / name, "| a |\n")

    monkeypatch.setattr(repro_mod, "reproduce", fake_reproduce)
    monkeypatch.setattr(bench_mod, "write_benchmarks", fake_bench)
    out = tmp_path / "r"
    link(out / ".casmm-write-test", victim.path)
    status, _, err = run([command, "--out", out, "--quiet"], capsys)
    assert status == 0, err
    assert (out / name).read_text() == "| a |\n"
    (out / name).unlink()
    link(out / name, victim.path)
    status, _, err = run([command, "--out", out, "--quiet"], capsys)
    refused(status, err, name, "symbolic link")
    victim.check()


# ----------------------------------------------------------------------------- unwritable destinations

UNWRITABLE = [
    ("init", lambda d: ["init", d / "design.toml"], "design.toml"),
    ("tune", lambda d: ["tune", "--objective", "bound", "--out", d / "g.json"], "--out"),
    ("tune-sampled", lambda d: ["tune", "--loop", "sampled", "--objective", "tracking", "--out", d / "g.json"],
     "--out"),
    ("verify", lambda d: ["verify", "--certificate-out", d / "c.json", "--samples", "100"], "--certificate-out"),
    ("export", lambda d: ["export", "--out", d / "e", "--steps", "10"], "--out"),
    ("sweep", lambda d: ["sweep", "SPEC", "--out", d / "s", "--quiet"], "--out"),
    ("sweep-report-to", lambda d: ["sweep", "SPEC", "--out", "OK", "--report-to", d / "r", "--quiet"], "--report-to"),
    ("reproduce", lambda d: ["reproduce", "--out", d / "r", "--quiet"], "--out"),
    ("bench", lambda d: ["bench", "--out", d / "r", "--quiet"], "--out"),
]


@pytest.mark.parametrize("name,argv,needle", UNWRITABLE, ids=[u[0] for u in UNWRITABLE])
def test_unwritable_destination_is_one_line(tmp_path, capsys, name, argv, needle):
    """A destination under a regular file: ENOTDIR for every user, root included."""
    blocker = tmp_path / "file"
    blocker.write_bytes(VICTIM_TEXT)
    args = [str(tmp_path / "s.json") if a == "SPEC" else str(tmp_path / "ok") if a == "OK" else a
            for a in argv(blocker)]
    _spec(tmp_path)
    t0 = time.process_time()
    status, _, err = run(args, capsys)
    line = refused(status, err, needle)
    assert str(blocker) in line and ("Not a directory" in line or "not a folder" in line), line
    assert time.process_time() - t0 < 20, "refused only after the work"
    assert blocker.read_bytes() == VICTIM_TEXT


@pytest.mark.parametrize("command", ["export", "sweep", "reproduce", "bench"])
def test_out_that_is_a_file_is_refused(tmp_path, capsys, command):
    blocker = tmp_path / "file"
    blocker.write_bytes(VICTIM_TEXT)
    argv = {"export": ["export", "--out", blocker, "--steps", "10"],
            "sweep": ["sweep", _spec(tmp_path), "--out", blocker, "--quiet"],
            "reproduce": ["reproduce", "--out", blocker, "--quiet"], "bench": ["bench", "--out", blocker, "--quiet"]}
    status, _, err = run(argv[command], capsys)
    refused(status, err, "--out", "not a folder")
    assert blocker.read_bytes() == VICTIM_TEXT


# ------------------------------------------------------------------------ export's temporary folders

def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_a_killed_export_is_cleaned_up_by_the_next(tmp_path):
    """SIGKILL a real export mid-build; its ``.e.tmp-HOST-PID-RANDOM`` folder goes at the next export,
    and nothing but casmm's own pattern with a dead owner is removed."""
    from casmm.export.codegen import _host_tag

    out = tmp_path / "e"
    proc = subprocess.Popen([sys.executable, "-m", "casmm", "export", "--out", str(out), "--steps", "10", "--build"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 60
    tmp = []
    while time.monotonic() < deadline and proc.poll() is None:
        tmp = [p for p in tmp_path.glob(".e.tmp-*") if (p / "Makefile").exists()]
        if tmp:
            break
        time.sleep(0.005)
    assert tmp, "the export finished (or failed) before its build started"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert tmp[0].is_dir() and not out.exists()
    assert re.fullmatch(rf"\.e\.tmp-{_host_tag()}-{proc.pid}-[0-9a-f]{{12}}", tmp[0].name)

    host, dead = _host_tag(), _dead_pid()
    keep = {
        f".e.tmp-{host}-{os.getpid()}-{'a' * 12}": "dir",           # an export in progress (alive)
        f".e.tmp-{'0' * 8 if host != '0' * 8 else '1' * 8}-{dead}-{'b' * 12}": "dir",   # another host's
        f".e.tmp-{host}-{dead}-{'c' * 12}": "link",                 # a link, not a folder casmm made
        f".e.old-{host}-{dead}-{'d' * 12}": "file",                 # a file of the pattern
        ".e.tmp-k3j2h1xy": "dir",                                   # an older casmm's mkdtemp name: owner unknown
        f".other.tmp-{host}-{dead}-{'e' * 12}": "dir",              # another export's
        f"e.tmp-{host}-{dead}-{'f' * 12}": "dir",                   # not hidden: not the pattern
    }
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "x").write_bytes(VICTIM_TEXT)
    for name, kind in keep.items():
        p = tmp_path / name
        if kind == "dir":
            p.mkdir()
            (p / "x").write_text("keep\n")
        elif kind == "link":
            p.symlink_to(outside)
        else:
            p.write_text("keep\n")
    stale_old = tmp_path / f".e.old-{host}-{dead}-{'9' * 12}"       # killed between the two renames
    stale_old.mkdir()
    (stale_old / "casmm_export.json").write_text("{}\n")

    r = cli(["export", "--out", out, "--steps", "10"])
    assert r.returncode == 0, r.stderr
    assert not tmp[0].exists() and not stale_old.exists()
    assert (out / "casmm_export.json").is_file()
    left = {p.name for p in tmp_path.iterdir()} - {"e", "outside"}
    assert left == set(keep), left
    assert (outside / "x").read_bytes() == VICTIM_TEXT and os.listdir(outside) == ["x"]


def test_remove_stale_temporaries_checks_the_owner(tmp_path):
    from casmm.export.codegen import _host_tag, remove_stale_temporaries

    host, dead = _host_tag(), _dead_pid()
    gone = tmp_path / f".e.tmp-{host}-{dead}-{'0' * 12}"
    alive = tmp_path / f".e.tmp-{host}-{os.getpid()}-{'1' * 12}"
    for p in (gone, alive):
        (p / "data").mkdir(parents=True)
    assert remove_stale_temporaries(tmp_path / "e") == [gone]
    assert alive.is_dir() and not gone.exists()


def test_export_json_lists_the_files_written(tmp_path, capsys):
    out = tmp_path / "e"
    status, stdout, _ = run(["export", "--out", out, "--steps", "10", "--json"], capsys)
    assert status == 0
    doc = json.loads(stdout)
    on_disk = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert doc["files"] == on_disk and "casmm_export.json" in on_disk and "manifest.json" not in on_disk
    manifest = json.loads((out / "casmm_export.json").read_text())
    assert set(manifest["files_sha256"]) == set(on_disk) - {"casmm_export.json"}


# -------------------------------------------------------------------------------- closed stdout, Ctrl-C

@pytest.mark.parametrize("argv", [["report", "--json"], ["report"], ["init", "{tmp}/d.toml", "--json"],
                                  ["sweep", "{tmp}/s.json", "--out", "{tmp}/st", "--no-report", "--json"],
                                  ["--version"], ["export", "--help"]],
                         ids=["report-json", "report", "init", "sweep", "version", "help"])
def test_closed_stdout_exits_quietly(tmp_path, argv):
    """``casmm report --json | head``: no "Broken pipe", no traceback; 141 (128 + SIGPIPE) once output was cut.

    stdout is a pipe whose read end is closed before the command starts, so every write fails
    (deterministic, unlike a real ``| head`` that may read everything first)."""
    _spec(tmp_path)
    argv = [a.format(tmp=tmp_path) for a in argv]
    r_fd, w_fd = os.pipe()
    os.close(r_fd)
    try:
        proc = subprocess.run([sys.executable, "-m", "casmm", *argv], stdout=w_fd, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(w_fd)
    assert "Broken pipe" not in proc.stderr and "Traceback" not in proc.stderr and "Exception" not in proc.stderr
    assert not [ln for ln in proc.stderr.splitlines() if ": error: " in ln], proc.stderr
    # argparse's --help/--version swallow the failed write themselves: exit 0, equally quiet
    assert proc.returncode == (0 if argv[-1] in ("--help", "--version") else EXIT_BROKEN_PIPE), proc.stderr
    if argv[0] == "init":
        assert (tmp_path / "d.toml").is_file()     # the file is written; only the summary line was lost


def _ki_then(kind):
    def fn():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            if kind is SystemError:   # what CPython raises when CasADi returns with the interrupt set
                raise SystemError("<built-in function Function_call> returned a result with an exception set") \
                    from exc
            raise kind("Error in Function::call for 'f'") from None   # context kept, cause suppressed
    return fn


@pytest.mark.parametrize("kind", [SystemError, RuntimeError, ValueError])
def test_an_interrupt_wrapped_by_casadi_is_130(capsys, kind):
    assert run_reporting_errors(_ki_then(kind), "casmm export") == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "casmm export: interrupted\n"


def test_a_system_error_without_interrupt_is_still_a_bug():
    def fn():
        raise SystemError("a real bug")

    with pytest.raises(SystemError, match="a real bug"):
        run_reporting_errors(fn, "casmm export")


def test_interrupt_inside_casadi_leaves_no_folder(tmp_path, capsys, monkeypatch):
    """In-process, deterministic: the generator raises CasADi's SystemError after writing into the
    temporary folder; exit 130, one line, neither the folder nor its temporary is left."""
    import casmm.export.codegen as codegen

    real = codegen._generate

    def interrupted(functions, folder):
        real(functions, folder)
        assert any(Path(folder).iterdir())
        _ki_then(SystemError)()

    monkeypatch.setattr(codegen, "_generate", interrupted)
    status, _, err = run(["export", "--out", tmp_path / "e", "--steps", "10"], capsys)
    assert status == EXIT_INTERRUPTED and err == ["casmm export: interrupted"]
    assert os.listdir(tmp_path) == []


def test_a_swallowed_interrupt_publishes_nothing(tmp_path, capsys, monkeypatch):
    """CasADi polls for Ctrl-C in long evaluations and can swallow the KeyboardInterrupt (seen: an
    interrupted ``export --build`` that exited 0 with its folder). The CLI's SIGINT handler records the
    interrupt first; the export then refuses to publish and the command exits 130."""
    import casmm.export.codegen as codegen
    from casmm._documents import interrupt_pending, mark_interrupted, write_text_atomic

    real = codegen._generate

    def swallowed(functions, folder):
        real(functions, folder)
        try:
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)   # the handler main() installed, as on Ctrl-C
        except KeyboardInterrupt:
            pass                                                   # ... and native code dropping the exception

    monkeypatch.setattr(codegen, "_generate", swallowed)
    status, _, err = run(["export", "--out", tmp_path / "e", "--steps", "10"], capsys)
    assert status == EXIT_INTERRUPTED and err == ["casmm export: interrupted"]
    assert os.listdir(tmp_path) == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored after the command
    assert not interrupt_pending()    # answered (130): an in-process caller goes on clean
    # the writers refuse while a record stands
    mark_interrupted()
    try:
        with pytest.raises(KeyboardInterrupt):
            write_text_atomic(tmp_path / "a.txt", "x")
    finally:
        mark_interrupted(False)
    assert os.listdir(tmp_path) == []
    assert write_text_atomic(tmp_path / "a.txt", "x").read_text() == "x"


@pytest.mark.parametrize("phase", ["generate", "build"])
def test_ctrl_c_of_export_build_is_130_and_clean(tmp_path, phase):
    """SIGINT to the whole process group (what Ctrl-C does) while CasADi generates or make builds."""
    out = tmp_path / "e"
    proc = subprocess.Popen([sys.executable, "-m", "casmm", "export", "--out", str(out), "--steps", "10", "--build"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        tmp = list(tmp_path.glob(".e.tmp-*"))
        if tmp and (phase == "generate" or (tmp[0] / "Makefile").exists()):
            break
        time.sleep(0.002)
    assert proc.poll() is None, "the export ended before the interrupt"
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert lines[-1] == "casmm export: interrupted" and "Traceback" not in stderr, stderr
    assert os.listdir(tmp_path) == [], "a partial output or temporary folder was left"


# ------------------------------------------------------------------------------ a guard for new writers

#: Modules allowed to open files for writing themselves, and why that cannot reach outside a folder.
SANCTIONED = {
    "casmm/_documents.py": "the writers: O_EXCL|O_NOFOLLOW temporary + rename, links refused",
    "casmm/store.py": "atomic_write_* (through _documents), ArrayCache in casmm's cache (mkstemp: "
                      "O_EXCL|O_NOFOLLOW), RowStore opened O_NOFOLLOW",
    "casmm/compiled.py": "inside a fresh mkdtemp folder of casmm's cache, renamed into place",
    "casmm/design/io.py": "O_CREAT|O_EXCL temporary (fails on a link) + rename; a linked target refused first",
    "casmm/export/codegen.py": "inside the export's new private temporary folder, renamed into place",
    "casmm/report/plots.py": "savefig into a BytesIO, then atomic_write_bytes",
    "casmm/sweep/store.py": ".lock opened O_NOFOLLOW; Parquet written into a BytesIO, then atomic_write_bytes",
    "casmm/cli.py": "os.open(os.devnull) to silence a closed stdout",
}
#: Known raw writers that another part of issue 27 replaces (the certificate reader/writer's owner):
#: tolerated while present, and listed so that nothing else slips in beside them.
PENDING: set = set()   # modules allowed a raw write until they move to the sanctioned writer (none left)

_RAW_WRITE = re.compile(r"\.write_text\(|\.write_bytes\(|\bopen\([^)]*['\"][wax]b?\+?['\"]|os\.fdopen\(|\.savefig\("
                        r"|np\.save(z|txt)?\(|to_parquet\(|json\.dump\(|os\.open\(|write_table\(|mkdtemp|mkstemp")


def test_no_raw_writes_outside_the_writers():
    """Every other module writes through :mod:`casmm._documents` / :mod:`casmm.store`, which refuse links."""
    offenders = []
    for path in sorted((ROOT / "casmm").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in SANCTIONED or rel in PENDING:
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if _RAW_WRITE.search(code) and not code.lstrip().startswith(('"', "'")):
                offenders.append(f"{rel}:{n}: {line.strip()}")
    assert not offenders, "raw file writes (use casmm.store.atomic_write_* or casmm._documents):\n" + \
        "\n".join(offenders)
    for rel in SANCTIONED:   # each entry still names a module (a stale allowance would hide a new one)
        assert (ROOT / rel).is_file(), rel
