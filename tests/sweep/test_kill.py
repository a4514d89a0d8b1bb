"""A sweep SIGKILLed at random instants and rerun: the store ends as an uninterrupted run's, 0 lost, 0 duplicated.

The sweep is a real process (``run_sweep`` of a small spec) killed at seeded random instants after it
reported its first finished chunk, so a kill may fall inside a chunk's evaluation, inside the
write of a part (temporary file, before or after the rename) or between chunks. After every kill
the store is read (whole parts only, no duplicates); a last run completes it.
"""

import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from casmm.sweep import read_table, run_sweep, spec_from_dict
from tests.sweep.conftest import assert_same_rows, small_raw, store_rows

REPO = Path(__file__).resolve().parents[2]
SEED = 20261216
N_KILLS = 4
RAW = small_raw(n=90, chunk=2, horizon=[1.0, 2.0, 3.0])

_SWEEPER = textwrap.dedent("""
    import json, sys
    from casmm.sweep import run_sweep, spec_from_dict
    spec = spec_from_dict(json.loads(sys.argv[2]))
    run_sweep(spec, sys.argv[1], workers=1, progress=lambda line: print(line, flush=True))
    print("done", flush=True)
""")


def test_sigkill_at_random_instants_then_resume(tmp_path):
    rng = np.random.default_rng(SEED)
    spec = spec_from_dict(RAW)
    out = tmp_path / "killed"
    seen = []
    # the first kill 20 ms after the first stored chunk (inside the sweep on any machine), the others
    # at random instants, which may fall in the start-up of a resumed run as well
    delays = [0.02, *rng.uniform(0.0, 0.25, N_KILLS - 1)]
    for delay in delays:
        proc = subprocess.Popen([sys.executable, "-c", _SWEEPER, str(out), json.dumps(RAW)], cwd=REPO,
                                stdout=subprocess.PIPE, text=True)
        line = proc.stdout.readline()          # the first chunk of this run is stored
        assert line, "the sweeper ended before its first chunk"
        if line.strip() != "done":
            try:
                proc.wait(timeout=float(delay))
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        table, info = read_table(out)
        idx = table.column("index").to_pylist()
        assert len(idx) == len(set(idx)) and info["duplicates"] == 0 and info["conflicts"] == 0
        assert len(idx) >= (seen[-1] if seen else 1)  # nothing stored is ever lost
        seen.append(len(idx))
    final = run_sweep(spec, out, workers=1)
    assert final.reused == seen[-1] and final.computed == 90 - seen[-1]
    run_sweep(spec, tmp_path / "whole", workers=1)
    assert_same_rows(store_rows(tmp_path / "whole"), store_rows(out))
    assert list(store_rows(out)["index"]) == list(range(90))
    assert seen[0] < 90, f"no kill landed inside the sweep: {seen}"
