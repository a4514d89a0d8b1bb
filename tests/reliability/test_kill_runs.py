"""Long runs SIGKILLed at seeded random instants: the rerun finishes with the unkilled run's results.

What is killed (a real process group, ``SIGKILL``, no chance to clean up):

* ``casmm reproduce --out DIR`` with its run cache in a temporary ``$CASMM_CACHE_DIR``: once while
  the Table 6 runs are computed and once while table6 and Figures 3-6 are written (default suite);
  the slow variant adds a kill in the fidelity runs and one while the last reports are written;
* ``casmm tune --objective tracking --max-iter 2 --no-baseline`` (slow: a reference and a rerun
  take ~17 s each on 2 cores);
* ``studies/gain_study.py --quick`` (slow: minutes).

The instants are drawn from a seeded generator and placed by what the process prints (the n-th
finished run, the stage being written) plus a random delay, so they land in the intended phase on
a slow machine as on a fast one; no timing is asserted. After each kill every visible file the
run left must be whole (no empty file, PNGs with their end chunk, JSON that parses, CSV rows as
long as the header, text ending in a newline); after the final rerun the folder must hold the same
files as an unkilled run's, with equal content: :func:`casmm.report.compare.compare_results` for
the files it knows (every number bit for bit, wall times aside), byte equality for the rest
(figures included), and README.md compared without its wall time.

Compiled libraries are shared with the test session's cache (a symlink ``compiled`` in each
temporary cache root): they are content-addressed, their own kill-safety is tested in
tests/test_compiled.py, and rebuilding them would only cost time.
"""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from casmm.compiled import compiler_available
from casmm.report.compare import FILES, RUN_BOOKKEEPING, Rules, compare_results, compare_text
from casmm.store import cache_dir

REPO = Path(__file__).resolve().parents[2]
SEED = 20261216
#: Every process here finishes in well under this (s) on 2 shared cores; only a hang reaches it.
TIMEOUT_S = 900

#: README.md states the run's wall time ("took 33.6 s in total"); that number measures the machine.
README_RULES = Rules(strip=RUN_BOOKKEEPING + (r"took \d+(?:\.\d+)? s in total",))

#: The stdout line that closes one configuration of ``casmm reproduce`` (its headline metric).
RUN_LINE_MARKS = ("rmse_x=", "heading_range=")

pytestmark = pytest.mark.skipif(not compiler_available(), reason="casmm reproduce/tune here use the compiled backend")


# ---------------------------------------------------------------- processes


def _cache_root(path: Path) -> Path:
    """A fresh cache root whose ``compiled`` folder is the session's (libraries reused)."""
    path.mkdir(parents=True, exist_ok=True)
    shared = cache_dir("compiled")
    shared.mkdir(parents=True, exist_ok=True)
    link = path / "compiled"
    if not link.exists():
        link.symlink_to(shared, target_is_directory=True)
    return path


def _env(cache_root: Path) -> dict:
    env = dict(os.environ, CASMM_CACHE_DIR=str(cache_root), PYTHONUNBUFFERED="1")
    env.pop("MPLBACKEND", None)  # the figures must be written headless without being told a backend
    return env


class Proc:
    """A child process group whose output lines are collected as they come (for kill triggers)."""

    def __init__(self, argv, env, cwd=REPO):
        self.p = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, text=True, start_new_session=True)
        self.lines: list[str] = []
        self.cond = threading.Condition()
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            with self.cond:
                self.lines.append(line.rstrip("\n"))
                self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def count(self, pred) -> int:
        return sum(1 for ln in self.lines if pred(ln))

    def wait_for(self, pred, n: int = 1) -> bool:
        """Block until ``n`` output lines satisfy ``pred`` (True) or the process ends first (False)."""
        deadline = time.monotonic() + TIMEOUT_S
        with self.cond:
            while self.count(pred) < n:
                if self.p.poll() is not None and not self.reader.is_alive():
                    return False
                if time.monotonic() > deadline:
                    raise AssertionError(f"no line {n} after {TIMEOUT_S} s:\n" + "\n".join(self.lines[-20:]))
                self.cond.wait(timeout=0.2)
        return True

    def kill_after(self, delay: float) -> bool:
        """SIGKILL the whole group after ``delay`` s; False if it had finished by then."""
        try:
            self.p.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait()
            self.reader.join(timeout=10)
            return True
        self.reader.join(timeout=10)
        return False

    def finish(self) -> str:
        rc = self.p.wait(timeout=TIMEOUT_S)
        self.reader.join(timeout=10)
        text = "\n".join(self.lines)
        assert rc == 0, f"exit {rc}:\n{text[-3000:]}"
        return text


def _kill_at(argv, env, pred, n: int, delay: float) -> bool:
    """Start ``argv``, SIGKILL it ``delay`` s after its ``n``-th line matching ``pred``; True if killed."""
    proc = Proc(argv, env)
    if not proc.wait_for(pred, n):
        proc.finish()
        return False
    return proc.kill_after(delay)


def _is_run_line(line: str) -> bool:
    return line.startswith("  ") and any(m in line for m in RUN_LINE_MARKS)


# ---------------------------------------------------------------- checks


def _visible(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))


def assert_whole(folder: Path) -> None:
    """Every visible file in ``folder`` is complete (an atomic write leaves nothing else)."""
    for p in _visible(folder):
        data = p.read_bytes()
        assert data, f"{p.name}: empty"
        if p.suffix == ".png":
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and data.endswith(b"IEND\xaeB`\x82"), f"{p.name}: partial PNG"
        elif p.suffix == ".json":
            json.loads(data)
        elif p.suffix == ".jsonl":
            pass  # a results store: its own reader drops a cut last line (tests/test_store.py)
        elif p.suffix == ".csv":
            rows = list(csv.reader(io.StringIO(data.decode(), newline="")))
            assert len(rows) >= 2 and all(len(r) == len(rows[0]) for r in rows), f"{p.name}: partial CSV"
        else:
            assert data.decode().endswith("\n"), f"{p.name}: cut text"


def assert_same_results(new: Path, ref: Path, exclude=()) -> None:
    """``new`` holds the files of ``ref`` with equal content (numbers bit for bit, wall times aside).

    ``exclude``: files present in both but not compared (their content depends on wall time).
    """
    names = [p.name for p in _visible(ref)]
    assert [p.name for p in _visible(new)] == names
    known = [n for n in names if n in FILES]
    for fc in compare_results(new, files=known, against=ref):
        assert fc.status == "compared" and not fc.differences, f"{fc.name}: {fc.status} {fc.differences[:5]}"
    for n in names:
        if n in FILES or n in exclude:
            continue
        if n == "README.md":
            fc = compare_text(n, (ref / n).read_text(), (new / n).read_text(), README_RULES)
            assert not fc.differences, f"README.md: {fc.differences[:5]}"
        else:
            assert (new / n).read_bytes() == (ref / n).read_bytes(), f"{n}: differs from the unkilled run"


# ---------------------------------------------------------------- casmm reproduce


REPRODUCE = [sys.executable, "-m", "casmm", "reproduce"]


@pytest.fixture(scope="module")
def reproduce_reference(tmp_path_factory):
    """An unkilled ``casmm reproduce`` (own cold run cache), started at once so it overlaps the kills."""
    base = tmp_path_factory.mktemp("reproduce-ref")
    out = base / "out"
    proc = Proc(REPRODUCE + ["--out", str(out)], _env(_cache_root(base / "cache")))
    done = []

    def folder() -> Path:
        if not done:
            proc.finish()
            done.append(True)
        return out

    yield folder
    if proc.p.poll() is None:
        os.killpg(proc.p.pid, signal.SIGKILL)


def test_reproduce_killed_in_the_runs_and_in_the_reports(tmp_path, reproduce_reference):
    rng = np.random.default_rng(SEED)
    out, env = tmp_path / "out", _env(_cache_root(tmp_path / "cache"))
    argv = REPRODUCE + ["--out", str(out)]
    # 1. during the Table 6 runs: after the k-th finished run (k = 1..3) plus a random delay
    k = int(rng.integers(1, 4))
    assert _kill_at(argv, env, _is_run_line, k, float(rng.uniform(0.0, 0.8))), "finished before the kill"
    assert_whole(out)
    # 2. the rerun, while table6.md/csv and Figures 3-6 are written (after the 4th run line)
    assert _kill_at(argv, env, _is_run_line, 4, float(rng.uniform(0.0, 1.5))), "finished before the kill"
    assert_whole(out)
    Proc(argv, env).finish()
    assert_whole(out)
    assert_same_results(out, reproduce_reference())


@pytest.mark.slow
def test_reproduce_killed_late(tmp_path, reproduce_reference):
    """Kills in the fidelity/null-space runs and while the last reports are written, then a rerun."""
    rng = np.random.default_rng(SEED + 1)
    out, env = tmp_path / "out", _env(_cache_root(tmp_path / "cache"))
    argv = REPRODUCE + ["--out", str(out)]
    n_runs = 28  # casmm.report.reproduce.N_RUNS
    assert _kill_at(argv, env, _is_run_line, int(rng.integers(5, n_runs)), float(rng.uniform(0.0, 0.8)))
    assert_whole(out)
    # after the last run: fidelity.md's second part, the self-motion figure, README.md, summary.json
    assert _kill_at(argv, env, _is_run_line, n_runs, float(rng.uniform(0.0, 0.6)))
    assert_whole(out)
    Proc(argv, env).finish()
    assert_whole(out)
    assert_same_results(out, reproduce_reference())


# ---------------------------------------------------------------- casmm tune


TUNE = [sys.executable, "-m", "casmm", "tune", "--objective", "tracking", "--max-iter", "2", "--no-baseline"]


@pytest.mark.slow
def test_tune_killed_then_rerun(tmp_path):
    rng = np.random.default_rng(SEED + 2)
    ref_dir, out_dir = tmp_path / "ref", tmp_path / "out"
    ref_dir.mkdir()
    out_dir.mkdir()
    ref = Proc(TUNE + ["--out", str(ref_dir / "gains.json")], _env(_cache_root(tmp_path / "cache-ref")))
    env = _env(_cache_root(tmp_path / "cache"))
    argv = TUNE + ["--out", str(out_dir / "gains.json")]
    # in the search (after the objective is compiled) or before it
    stage = ("gradient search", "iter 1/")[int(rng.integers(0, 2))]
    assert _kill_at(argv, env, lambda ln: stage in ln, 1, float(rng.uniform(0.0, 1.5)))
    assert_whole(out_dir)
    assert not (out_dir / "gains.json").exists(), "a killed tune left a gains file"
    Proc(argv, env).finish()
    ref.finish()
    assert_whole(out_dir)
    a, b = (json.loads((d / "gains.json").read_text()) for d in (ref_dir, out_dir))
    a.pop("out", None), b.pop("out", None)
    assert a == b


# ---------------------------------------------------------------- a study


GAIN_STUDY = [sys.executable, str(REPO / "studies" / "gain_study.py"), "--quick"]


@pytest.mark.slow
def test_gain_study_killed_then_resumed(tmp_path):
    """Killed during the study rows, resumed from its rows file: the same files as an unkilled run."""
    rng = np.random.default_rng(SEED + 3)
    ref_out, out = tmp_path / "ref", tmp_path / "out"
    ref = Proc(GAIN_STUDY + ["--out", str(ref_out)], _env(_cache_root(tmp_path / "cache-ref")))
    env = _env(_cache_root(tmp_path / "cache"))
    argv = GAIN_STUDY + ["--out", str(out)]
    row_line = lambda ln: "rows]" in ln  # noqa: E731  (the Progress lines of the study rows)
    assert _kill_at(argv, env, row_line, int(rng.integers(1, 4)), float(rng.uniform(0.0, 2.0)))
    assert_whole(out)
    Proc(argv, env).finish()
    ref.finish()
    assert_whole(out)
    # not compared: the Nelder-Mead baseline runs for the gradient run's *wall time* (its rows of
    # gain_study.csv/.md are skipped by casmm.report.compare's rules), so the tuning record, the figure
    # that plots it and the resume file differ between any two runs, killed or not
    assert_same_results(out, ref_out, exclude=("gain_study_tuned.json", "gain_study.png", "gain_study_rows.jsonl"))
