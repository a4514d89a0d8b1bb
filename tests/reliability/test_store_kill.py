"""A RowStore writer SIGKILLed at random instants: every reopen sees whole rows, and resuming loses none.

The writer is a real process appending rows of a deterministic payload (so a damaged row would be
seen as a wrong value, not only as bad JSON), killed at seeded random instants after it opened the
store; each instant may fall between two (forced short) writes of one line, between a write and
its ``fsync``, or in Python code.
After every kill the store is reopened and checked; at the end a last run completes the job and
the file holds every key exactly once.
"""

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from casmm.store import RowStore

REPO = Path(__file__).resolve().parents[2]
SEED = 20260611
N_ROWS = 200
N_KILLS = 8
STAMP = "kill-test"

_WRITER = textwrap.dedent("""
    import os, sys, time
    from casmm.store import RowStore
    from tests.reliability.test_store_kill import payload, N_ROWS, STAMP

    if sys.argv[2] == "short-writes":
        # the kernel may return a short write (a signal, NFS, a full pipe); RowStore loops until the
        # line is out. Forcing 4 kB writes with a pause makes a kill in the middle of a line likely.
        write = os.write
        def short_write(fd, data):
            time.sleep(0.0005)
            return write(fd, data[:4096])
        os.write = short_write
    store = RowStore(sys.argv[1], stamp=STAMP)
    print("open", len(store), flush=True)
    for i in range(N_ROWS):
        key = f"row-{i:04d}"
        if key not in store:  # resume: what is stored is done
            store.add({"key": key, "values": payload(i)})
    print("done", flush=True)
""")


def payload(i: int) -> list:
    """Row i's numbers: ~40 kB of JSON, so a kill can land inside a write."""
    return [round(i + k / 7.0, 12) for k in range(2000)]


def _check(path: Path) -> set:
    """Reopen: every row is whole and right; return the stored keys."""
    with RowStore(path, stamp=STAMP) as s:
        for key, row in s.rows.items():
            assert row["values"] == payload(int(key[4:])), key
        return set(s.rows)


def test_killed_writer_loses_nothing_and_duplicates_nothing(tmp_path):
    rng = np.random.default_rng(SEED)
    path = tmp_path / "rows.jsonl"
    seen, tails = [], 0
    for _ in range(N_KILLS):
        proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path), "short-writes"], cwd=REPO,
                                stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().startswith("open"), proc.stderr.read()
            time.sleep(rng.uniform(0.0, 0.3))  # ~0-30 rows at ~10 ms per row
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
        raw = path.read_bytes()
        tails += not raw.endswith(b"\n")  # a kill inside a line: the next open must drop it
        keys = _check(path)
        assert not seen or keys >= seen[-1], "a row stored before a kill was lost"
        seen.append(keys)
    done = subprocess.run([sys.executable, "-c", _WRITER, str(path), "whole-writes"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and done.stdout.split()[-1] == "done", done.stderr
    keys = _check(path)
    assert keys == {f"row-{i:04d}" for i in range(N_ROWS)}  # 0 lost
    lines = path.read_text().splitlines()
    assert json.loads(lines[0]) == {"__stamp__": STAMP}
    file_keys = [json.loads(ln)["key"] for ln in lines[1:]]
    assert len(file_keys) == len(set(file_keys)) == N_ROWS  # 0 duplicated
    # the kills did interrupt the job (the test exercises resuming, not a run that had finished)
    assert len(seen[0]) < N_ROWS
    print(f"kills={N_KILLS} rows after each kill={[len(k) for k in seen]} cut last lines seen={tails}")
