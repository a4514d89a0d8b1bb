"""studies/reproduce_all.py: the dependency graph of ``make reproduce`` and the two-worker runner.

The runner is exercised with tiny ``python -c`` steps: what is asserted is behaviour (which step
started after which, what the logs and the terminal received, which steps a failure stopped), never
a speed.
"""

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

from casmm.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def _load():
    spec = importlib.util.spec_from_file_location("reproduce_all", ROOT / "studies" / "reproduce_all.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("reproduce_all", mod)   # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


ra = _load()
Step = ra.Step

# each step appends "start NAME" / "end NAME" to a shared journal, so the tests read the order
JOURNAL = ("import pathlib, sys, time; j = pathlib.Path(sys.argv[1]); n = sys.argv[2]\n"
           "def say(w):\n    with open(j, 'a') as f: f.write(w + ' ' + n + '\\n')\n")


def _step(name, body="", needs=(), journal=None, cost=0.0):
    code = JOURNAL + "say('start')\n" + body + "\nsay('end')\n"
    return Step(name, ("python", "-c", code, str(journal), name), needs=tuple(needs), cost_s=cost)


def _events(journal):
    return journal.read_text().split("\n")[:-1]


def test_make_reproduce_runs_every_step_of_the_graph():
    """The Makefile's reproduce target runs this script, and the script's steps are the seven studies."""
    make = (ROOT / "Makefile").read_text()
    recipe = re.search(r"^reproduce: .*\n((?:\t.*\n)+)", make, re.M).group(1)
    assert "studies/reproduce_all.py" in recipe
    steps = ra.default_steps()
    ra.check_graph(steps)
    scripts = {s.argv[1] for s in steps if s.argv[1].startswith("studies/")}
    on_disk = {f"studies/{p.name}" for p in (ROOT / "studies").glob("*.py")}
    # every study except the orchestrator itself and the comparison (make compare runs that one)
    assert scripts == on_disk - {"studies/reproduce_all.py", "studies/compare_results.py"}


def test_every_file_a_step_reads_comes_from_a_step_it_needs():
    steps = {s.name: s for s in ra.default_steps()}
    for s in steps.values():
        for f in s.reads:
            assert any(f in steps[n].writes for n in s.needs), (s.name, f)


def test_no_study_reads_another_steps_output_behind_the_graphs_back():
    """A study whose source names a file another step writes must need that step (a hidden edge would
    let the two run side by side and read a half-finished or stale file)."""
    steps = ra.default_steps()
    for s in steps:
        if not s.argv[1].endswith(".py"):
            continue
        text = (ROOT / s.argv[1]).read_text()
        for t in steps:
            for f in t.writes:
                if t.name != s.name and f in text:
                    assert t.name in s.needs, f"{s.name} names {f} (written by {t.name}) but does not need it"


@pytest.mark.parametrize("steps, match", [
    ((Step("a", ("true",)), Step("a", ("true",))), r"'a' is used twice"),
    ((Step("a", ("true",), needs=("b",)),), r"step 'a': needs 'b', which is not a step"),
    ((Step("a", ("true",), needs=("c",)), Step("b", ("true",), needs=("a",)), Step("c", ("true",), needs=("b",))),
     r"form a cycle"),
])
def test_a_bad_graph_is_one_config_error_line(steps, match):
    with pytest.raises(ConfigError, match=match) as info:
        ra.check_graph(steps)
    assert "\n" not in str(info.value)


def test_chain_costs_add_the_longest_chain_below_each_step():
    steps = (Step("a", ("true",), cost_s=1), Step("b", ("true",), needs=("a",), cost_s=5),
             Step("c", ("true",), needs=("a",), cost_s=2), Step("d", ("true",), cost_s=3))
    assert ra.chain_costs(steps) == {"a": 6.0, "b": 5.0, "c": 2.0, "d": 3.0}


def test_independent_steps_run_side_by_side_and_a_dependent_one_after(tmp_path):
    """``x`` and ``y`` each wait for the other to have started (a barrier): both finish only if they
    overlap; ``z`` needs both and must start after both ended."""
    j = tmp_path / "journal"
    wait = ("other = {'x': 'y', 'y': 'x'}[n]\nt = time.monotonic()\n"
            "while 'start ' + other not in j.read_text():\n"
            "    assert time.monotonic() - t < 60, 'the other step never started'\n    time.sleep(0.02)")
    steps = (_step("x", wait, journal=j), _step("y", wait, journal=j), _step("z", needs=("x", "y"), journal=j))
    res = ra.run_steps(steps, jobs=2, logs=tmp_path / "logs", stream=None)
    assert [r.status for r in res] == ["ok", "ok", "ok"], [r.log for r in res]
    ev = _events(j)
    assert ev.index("start z") > max(ev.index("end x"), ev.index("end y"))


def test_one_worker_runs_one_step_at_a_time_longest_chain_first(tmp_path):
    j = tmp_path / "journal"
    steps = (_step("short", journal=j, cost=1), _step("long", journal=j, cost=10),
             _step("after", needs=("short",), journal=j, cost=20))
    res = ra.run_steps(steps, jobs=1, logs=tmp_path / "logs", stream=None)
    assert all(r.status == "ok" for r in res)
    # short heads the chain short -> after (21 s) and starts before long (10 s)
    assert _events(j) == ["start short", "end short", "start after", "end after", "start long", "end long"]


def test_output_goes_prefixed_to_the_stream_and_whole_to_the_log(tmp_path):
    steps = (Step("talk", ("python", "-c", "import sys; print('to out'); print('to err', file=sys.stderr)")),)

    class Sink:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    sink = Sink()
    (r,) = ra.run_steps(steps, jobs=2, logs=tmp_path / "logs", stream=sink)
    assert r.status == "ok" and r.returncode == 0
    assert "talk | to out\n" in sink.text and "talk | to err\n" in sink.text
    log = Path(r.log).read_text()
    assert "to out\n" in log and "to err\n" in log and "# exit status 0" in log


def test_the_first_failure_stops_the_run_and_names_the_step(tmp_path):
    """``bad`` fails while ``slow`` runs: ``slow`` is terminated, ``later`` (needs bad) never starts,
    ``queued`` (independent, waiting for a worker) is not started either."""
    j = tmp_path / "journal"
    steps = (_step("slow", "time.sleep(120)", journal=j, cost=100),
             _step("bad", "time.sleep(0.3); print('bad news'); sys.exit(3)", journal=j, cost=50),
             _step("later", needs=("bad",), journal=j),
             _step("queued", journal=j))
    res = {r.name: r for r in ra.run_steps(steps, jobs=2, logs=tmp_path / "logs", stream=None)}
    assert res["bad"].status == "failed" and res["bad"].returncode == 3
    assert "bad news" in Path(res["bad"].log).read_text()
    assert res["slow"].status == "stopped" and res["slow"].returncode < 0    # killed by SIGTERM
    assert res["later"].status == "not run" and res["queued"].status == "not run"
    assert "end slow" not in _events(j)


def test_cpu_time_counts_the_steps_children(tmp_path):
    """A step whose child burns 0.3 s of CPU is charged at least that (os.wait4 of the step's process)."""
    burn = ("import subprocess, sys; subprocess.run([sys.executable, '-c', "
            "'import time\\nwhile time.process_time() < 0.3: pass'], check=True)")
    (r,) = ra.run_steps((Step("burn", ("python", "-c", burn)),), jobs=1, logs=tmp_path / "logs", stream=None)
    assert r.status == "ok"
    assert r.cpu_s >= 0.3       # the grandchild spun until its own CPU clock read 0.3 s
    assert r.wall_s > 0


def test_main_prints_the_timing_table_and_exits_with_the_failed_steps_status(tmp_path, monkeypatch, capsys):
    steps = (Step("fine", ("python", "-c", "print('hello')")), Step("broken", ("python", "-c", "raise SystemExit(5)"),
                                                                    needs=("fine",)))
    monkeypatch.setattr(ra, "default_steps", lambda sweep_n=ra.SWEEP_N: steps)
    logs = tmp_path / "logs"
    assert ra.main(["--logs", str(logs), "--jobs", "2"]) == 5
    out, err = capsys.readouterr()
    assert "| fine | ok |" in out and "| broken | failed |" in out and "Total: wall" in out
    assert "step 'broken' failed with exit status 5" in err and "broken.log" in err
    assert len(err.strip().splitlines()) == 1
    data = json.loads((logs / "timing.json").read_text())
    assert [s["status"] for s in data["steps"]] == ["ok", "failed"]
    assert "| broken | failed |" in (logs / "timing.md").read_text()


def test_main_only_and_list(tmp_path, monkeypatch, capsys):
    steps = (Step("a", ("python", "-c", "print('A')")), Step("b", ("python", "-c", "print('B')"), needs=("a",)))
    monkeypatch.setattr(ra, "default_steps", lambda sweep_n=ra.SWEEP_N: steps)
    assert ra.main(["--list"]) == 0
    assert "b" in capsys.readouterr().out
    # --only b: its need a is taken as done, so b runs alone
    assert ra.main(["--only", "b", "--logs", str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "| b | ok |" in out and "| a |" not in out


@pytest.mark.parametrize("argv", [["--jobs", "0"], ["--sweep-n", "0"], ["--only", "nope"]])
def test_bad_options_exit_2_with_one_line(argv, capsys):
    with pytest.raises(SystemExit) as info:
        ra.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("reproduce_all.py: error:") or "error:" in err[-1]


def test_steps_run_with_this_interpreter():
    assert ra._command(Step("a", ("python", "-V")))[0] == sys.executable
    assert ra._command(Step("a", ("make", "-v")))[0] == "make"
