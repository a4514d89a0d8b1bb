"""Property-based fuzzing of the input layer reachable without the CLI: gains files, RobotParams,
the surfaces and raw parameter vectors.

Contract (docs/architecture.md, issue 11): every input gives either a valid record or a
:class:`~casmm.errors.CasmmError` whose message is one line — never another exception, a signal or a
hang. Each example runs under a 5 s alarm, so a hang fails the test instead of stalling the suite.

Inputs that are known to break the contract today, in files this test does not own, are listed in
:data:`KNOWN` with the fix: the property counts them apart instead of failing, and one
``xfail(strict=True)`` test per finding pins a representative input, so the day it is fixed the
test XPASSes, fails as strict, and the finding is removed from :data:`KNOWN` (which then makes the
property strict for it too).

Runs are seeded (``derandomize=True``) and keep no example database, so CI sees the same inputs as a
developer; each property takes ~1-3 s. A larger campaign: ``CASMM_FUZZ_EXAMPLES=5000 pytest -s
tests/reliability/test_fuzz_inputs.py`` prints the counts per target (inputs / valid / clear errors /
known findings / other / hangs).
"""

from __future__ import annotations

import collections
import json
import os
import re
import signal
import tempfile
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is in the test extra (pip install -e '.[test]')")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from casmm.control.gains import GAIN_LAYOUT, Gains, ModelBasedGains, read_gains_file  # noqa: E402
from casmm.errors import CasmmError, ConfigError  # noqa: E402
from casmm.model.surfaces import Cylinder, Plane, TiltedPlane  # noqa: E402
from casmm.params import PARAM_NAMES, RobotParams, check_param_vector  # noqa: E402

MAX_EXAMPLES = int(os.environ.get("CASMM_FUZZ_EXAMPLES", "200"))
#: per example; a read or a constructor takes microseconds to milliseconds, so 5 s means a hang
HANG_S = 5.0
SETTINGS = settings(max_examples=MAX_EXAMPLES, deadline=2000, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


#: Findings: name -> (targets, predicate on (input, exception), where and how to fix).
KNOWN: dict = {}
#: Fixed findings of the first campaign (pinned below as plain tests): integers beyond the float
#: range (OverflowError), gains files nested ~1000 levels (RecursionError), RobotParams raising a
#: plain ValueError, numeric strings read as numbers.

#: target -> Counter of outcome kinds, filled by every property test (printed by the campaign).
COUNTS: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang(f"no answer within {HANG_S} s")


def outcome(target: str, fn, *args, **kwargs):
    """Call ``fn``; return ``(kind, result or exception)`` with kind valid | clear | known:NAME | other."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, HANG_S)
    try:
        result = fn(*args, **kwargs)
        kind = "valid"
    except Hang as exc:
        kind, result = "hang", exc
    except CasmmError as exc:
        msg = str(exc)
        kind, result = ("clear" if msg.strip() and "\n" not in msg else "unclear"), exc
    except Exception as exc:  # the property is exactly that nothing else escapes
        result = exc
        kind = next((f"known:{name}" for name, (targets, match, _) in KNOWN.items()
                     if target in targets and match(args or kwargs, exc)), "other")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    COUNTS[target][kind] += 1
    return kind, result


def _assert_contract(target, kind, result, given_input):
    assert kind in ("valid", "clear") or kind.startswith("known:"), (
        f"{target}({given_input!r:.300}) -> {kind}: {type(result).__name__}: {result}")


# ------------------------------------------------------------------------------------ strategies

#: numbers as JSON or Python can spell them, and the things that are not numbers
HUGE_INTS = st.sampled_from([10**309, -(10**400), 2**1024])
SCALARS = st.one_of(
    st.none(), st.booleans(), st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
    st.floats(1e-3, 1e4), st.text(max_size=8), st.sampled_from(["1", "2.5", "nan", "inf", "1e999", "-1", ""]),
)
JSON_VALUES = st.recursive(SCALARS, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                       max_size=4), max_leaves=12)
GAIN_VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=4), st.lists(st.lists(SCALARS, max_size=3), max_size=3),
                        st.lists(st.floats(1e-3, 1e4), min_size=3, max_size=3), JSON_VALUES)
ROBUST_KEYS = [name for name, _ in GAIN_LAYOUT["robust"]]
MB_KEYS = [name for name, _ in GAIN_LAYOUT["model-based"]]
GAIN_DICTS = st.one_of(
    st.fixed_dictionaries({k: GAIN_VALUES for k in ROBUST_KEYS}),  # the right keys, fuzzed values
    st.fixed_dictionaries({k: GAIN_VALUES for k in MB_KEYS}),
    st.fixed_dictionaries({k: st.floats(1e-3, 1e4) | st.lists(st.floats(1e-3, 1e4), min_size=3, max_size=3)
                           for k in ROBUST_KEYS}),  # mostly valid, so the valid branch is exercised
    st.dictionaries(st.sampled_from([*ROBUST_KEYS, *MB_KEYS, "x", "controller"]), GAIN_VALUES, max_size=6),
)
FILE_OBJECTS = st.one_of(
    JSON_VALUES, GAIN_DICTS,
    st.fixed_dictionaries({"gains": GAIN_DICTS | JSON_VALUES},
                          optional={"controller": st.sampled_from(["robust", "model-based", "pid"]) | JSON_VALUES,
                                    "source": JSON_VALUES}),
)
VALID_ROBUST = st.fixed_dictionaries({k: st.floats(1e-3, 1e5) | st.lists(st.floats(1e-3, 1e5), min_size=3, max_size=3)
                                      for k in ROBUST_KEYS[:3]} | {"K_lambda": st.floats(1e-3, 1e5)})
FILE_BYTES = st.one_of(
    FILE_OBJECTS.map(lambda o: json.dumps(o, allow_nan=True).encode()),  # NaN / Infinity literals included
    st.fixed_dictionaries({"gains": VALID_ROBUST}, optional={"controller": st.just("robust")}).map(
        lambda o: json.dumps(o).encode()),
    st.binary(max_size=40),
    st.text(max_size=40).map(str.encode),
)
ROBUST_OK = {"k": [48.6, 37.8, 468.0], "alpha1": [0.036, 0.036, 3.0], "alpha2": [28.0, 71.68, 0.0056],
             "K_lambda": [12250.0]}


@pytest.fixture(scope="module")
def folder():
    with tempfile.TemporaryDirectory(prefix="casmm-fuzz-") as d:
        yield Path(d)


# ------------------------------------------------------------------------------------ gains files

@SETTINGS
@given(data=FILE_BYTES, controller=st.sampled_from(["robust", "model-based"]))
@example(data=b"", controller="robust")
@example(data=b'{"gains": {"k": NaN, "alpha1": 1, "alpha2": 1, "K_lambda": 1}}', controller="robust")
@example(data=b'{"k": Infinity, "alpha1": 1, "alpha2": 1, "K_lambda": 1}', controller="robust")
@example(data=b'{"k": [true, true, true], "alpha1": 1, "alpha2": 1, "K_lambda": 1}', controller="robust")
@example(data=b'{"k": 1e999, "alpha1": 1, "alpha2": 1, "K_lambda": 1}', controller="robust")
@example(data=b'{"k": {"a": 1}, "alpha1": 1, "alpha2": 1, "K_lambda": 1}', controller="robust")
@example(data=b'{"k": 1' + b"0" * 320 + b', "alpha1": 1, "alpha2": 1, "K_lambda": 1}', controller="robust")
@example(data=b"[" * 5000 + b"]" * 5000, controller="robust")
@example(data=b"\xff\xfe{}", controller="model-based")
@example(data=json.dumps({"gains": ROBUST_OK, "controller": "model-based"}).encode(), controller="robust")
@example(data=json.dumps({"gains": ROBUST_OK, "controller": ["robust"]}).encode(), controller="robust")
@example(data=json.dumps(ROBUST_OK).encode(), controller="robust")
def test_gains_file_is_valid_or_a_clear_error(folder, data, controller):
    path = folder / "gains.json"
    path.write_bytes(data)
    kind, result = outcome("read_gains_file", read_gains_file, path, controller)
    _assert_contract("read_gains_file", kind, data, data)
    if kind == "valid":
        gains, provenance = result
        assert isinstance(gains, Gains if controller == "robust" else ModelBasedGains)
        assert isinstance(provenance, dict)
        obj = json.loads(data)
        if _holds_string(obj.get("gains", obj) if isinstance(obj, dict) else obj):
            COUNTS["read_gains_file"]["silent:numeric-string"] += 1  # the finding pinned below
    elif kind == "clear":
        # names the file, or the gain field and the expected form (a bad value: the file is not named,
        # which the CLI part of issue 11 may want to add)
        msg = str(result)
        assert f"gains file {path}" in msg or re.match(r"(Gains|ModelBasedGains)\.\w+: ", msg), msg


def _holds_string(value) -> bool:
    if isinstance(value, str):
        return True
    if isinstance(value, dict):
        return any(_holds_string(v) for v in value.values())
    return isinstance(value, list) and any(_holds_string(v) for v in value)


def test_gains_file_that_is_not_a_file_is_a_clear_error(folder):
    for path in (folder, folder / "missing.json", folder / ("x" * 300 + ".json")):
        kind, result = outcome("read_gains_file", read_gains_file, path)
        assert kind == "clear", (path, result)
        assert isinstance(result, ConfigError)


# ------------------------------------------------------------------------------------ RobotParams

PARAM_VALUES = st.one_of(SCALARS, HUGE_INTS, st.floats(-1.0, 2.0), st.lists(SCALARS, max_size=2), JSON_VALUES)


@SETTINGS
@given(kwargs=st.dictionaries(st.sampled_from(PARAM_NAMES), PARAM_VALUES, max_size=6)
       | st.dictionaries(st.sampled_from([n for n in PARAM_NAMES if n not in ("I_w_xx", "I_w_yy")]),
                         st.floats(1e-3, 10.0), max_size=6))
@example(kwargs={"m_p": True})
@example(kwargs={"m_p": "10"})
@example(kwargs={"l_1": float("inf")})
@example(kwargs={"I_w_xx": 0.1})
@example(kwargs={"z_cog": -0.5})
def test_robot_params_are_valid_or_a_clear_error(kwargs):
    kind, result = outcome("RobotParams", RobotParams, **kwargs)
    _assert_contract("RobotParams", kind, result, kwargs)
    if kind == "valid":
        v = result.vector()
        assert len(v) == len(PARAM_NAMES) and all(x == x and abs(x) != float("inf") for x in v)
        assert all(type(getattr(result, name)) is float for name in PARAM_NAMES)  # no bool or int kept


def test_unknown_robot_param_is_a_type_error_naming_it():
    """The Python convention for a wrong keyword (python-control rejects unknown options the same way)."""
    with pytest.raises(TypeError, match="m_q"):
        RobotParams(m_q=1.0)


@SETTINGS
@given(value=st.one_of(
    PARAM_VALUES, st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=25, max_size=25),
    st.lists(st.floats(-0.1, 2.0), min_size=24, max_size=26), st.lists(SCALARS | HUGE_INTS, min_size=25, max_size=25),
    st.lists(st.floats(0.5, 2.0), min_size=25, max_size=25).map(
        lambda f: [a * b for a, b in zip(RobotParams.paper().vector(), f)]),  # the paper's robot, scaled
))
@example(value=RobotParams.paper().vector().tolist())
@example(value=[True] * 25)
def test_param_vector_is_valid_or_a_clear_error(value):
    kind, result = outcome("check_param_vector", check_param_vector, value)
    _assert_contract("check_param_vector", kind, result, value)
    if kind == "valid":
        assert result.shape == (len(PARAM_NAMES),)


# ------------------------------------------------------------------------------------ surfaces

COORDS = st.one_of(PARAM_VALUES, HUGE_INTS, st.floats(0.1, 3.0),
                   st.lists(st.floats(allow_nan=True, allow_infinity=True) | SCALARS, min_size=3, max_size=3),
                   st.lists(st.floats(-3, 3), min_size=3, max_size=3))


@SETTINGS
@given(a=COORDS, b=COORDS, c=COORDS)
@example(a="abc", b=0.0, c=0.5)
@example(a=0.0, b=0.0, c=float("inf"))
@example(a=[float("nan"), 0, 1], b=[-0.9, 0, 0.1], c=0.5)
@example(a=[2.0, 0.0, 1.0], b=[0.0, 0.0, 0.0], c=0.5)
@example(a=[2.0, 0.0, 1.0], b=[0.0, 1.0, 0.0], c=0.5)
def test_surfaces_are_valid_or_a_clear_error(a, b, c):
    for target, fn, args, kwargs in (("Plane", Plane, (a,), {}),
                                     ("TiltedPlane", TiltedPlane, (), {"point": a, "normal": b}),
                                     ("Cylinder", Cylinder, (a, b, c), {})):
        kind, result = outcome(target, fn, *args, **kwargs)
        _assert_contract(target, kind, result, (args, kwargs))
        if kind == "valid" and target == "TiltedPlane":
            assert abs(sum(n * n for n in result.normal) - 1.0) < 1e-12  # normalised, finite


# ------------------------------------------------------------------------------------ the first campaign's findings, fixed

def test_finding_huge_int_is_a_clear_error():
    with pytest.raises(ConfigError):
        Plane(10**400)


def test_finding_deeply_nested_gains_file_is_a_clear_error(folder):
    path = folder / "deep.json"
    path.write_text("[" * 5000 + "]" * 5000)
    with pytest.raises(ConfigError):
        read_gains_file(path)


def test_finding_negative_mass_is_a_config_error():
    with pytest.raises(ConfigError):
        RobotParams(m_p=-1.0)


def test_finding_numeric_string_gain_is_refused(folder):
    path = folder / "strings.json"
    path.write_text(json.dumps({**ROBUST_OK, "k": ["1", "2", "3"]}))
    with pytest.raises(ConfigError):
        read_gains_file(path)


def test_former_findings_are_clear_errors_now():
    """Representative inputs of the first campaign's findings now give ConfigError (see KNOWN)."""
    for call in (lambda: Plane(10**400), lambda: RobotParams(l=0.0), lambda: RobotParams(I_w_xx=1.0)):
        with pytest.raises(ConfigError):
            call()
    kind, _ = outcome("Plane", Plane, "abc")
    assert kind == "clear"


# ------------------------------------------------------------------------------------ counts

@pytest.fixture(scope="module", autouse=True)
def _print_counts():
    """After the module: one line per target (shown with ``pytest -s``; the campaign's numbers)."""
    yield
    for target, c in sorted(COUNTS.items()):
        inputs = sum(v for k, v in c.items() if not k.startswith("silent:"))
        extra = " ".join(f"{k}={v}" for k, v in sorted(c.items()) if k.startswith(("known:", "silent:")))
        print(f"\nfuzz {target:18s} inputs={inputs:6d} valid={c['valid']:6d} clear={c['clear']:6d} "
              f"other={c['other']} hang={c['hang']} unclear={c['unclear']}  {extra}", end="")
    print()


def test_fuzz_reached_valid_and_invalid_inputs():
    """The strategies are not degenerate: every target saw valid inputs and clear errors (runs last)."""
    if len(COUNTS) < 6:
        pytest.skip("run with the property tests above")
    for target, c in COUNTS.items():
        assert c["valid"] > 0 and c["clear"] > 0, (target, dict(c))

