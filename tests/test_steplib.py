"""casmm.steplib: step Functions driven n times from C, the horizon length a runtime input.

The driver must give the numbers of CasADi's own ``mapaccum`` / ``fold`` of the same Function, bit
for bit (each call is the Function's generated code on the same inputs), refuse arrays that do not
fit, and compile the library without NULL tests of input loads only when that is safe.
"""

import numpy as np
import pytest

casadi = pytest.importorskip("casadi")

from casmm.compiled import compiler_available, without_input_tests  # noqa: E402
from casmm.errors import ConfigError  # noqa: E402
from casmm.steplib import compile_step_library  # noqa: E402

pytestmark = pytest.mark.skipif(not compiler_available(), reason="no C compiler: nothing to compile")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    ca = casadi
    x, t, g = ca.SX.sym("x", 2), ca.SX.sym("t"), ca.SX.sym("g", 2)
    # sin and cos of one angle (paired into sincos once the input tests are gone) and of a sum
    xn = ca.vertcat(x[0] * g[0] + ca.sin(x[1]) * ca.cos(t), x[1] + 0.01 * ca.cos(x[1]) + g[1] * ca.sin(x[0] + t))
    f = ca.Function("toy_step", [x, t, g], [xn, ca.vertcat(x[0] * t, x[1], ca.sin(x[1]))], ["x", "t", "g"],
                    ["x_next", "y"])
    lib = compile_step_library("toy-1", lambda: [f], name="toylib", names=["toy_step"], flags=("-O2",),
                               cache_dir=tmp_path_factory.mktemp("steplib"))
    return f, lib


def test_driver_equals_mapaccum_and_fold(toy):
    f, lib = toy
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 10, 257):
        x0, t, g = rng.normal(size=2), rng.uniform(0, 10, n), np.array([0.97, 0.3])
        X, Y = np.empty((n, 2)), np.empty((n, 3))
        lib.drive("toy_step", n, [(x0, True), (t, True), (g, False)], [X, Y], acc=(0, 0))
        M = f.mapaccum(n)(x0, t[None, :], g)
        assert np.array_equal(np.asarray(M[0]).T, X) and np.array_equal(np.asarray(M[1]).T, Y)
        xf = np.empty(2)  # the fold's two alternating buffers end in the output array for every parity of n
        lib.drive("toy_step", n, [(x0, True), (t, True), (g, False)], [xf, None], acc=(0, 0), fold=True)
        assert np.array_equal(xf, X[-1])


def test_driver_is_a_map_without_accumulator(toy):
    f, lib = toy
    n = 40
    x = np.random.default_rng(2).normal(size=(n, 2))
    t = np.linspace(0, 1, n)
    X, Y = np.empty((n, 2)), np.empty((n, 3))
    lib.drive("toy_step", n, [(x, True), (t, True), (np.array([1.0, 2.0]), False)], [X, Y])
    M = f.map(n)(x.T, t[None, :], np.array([1.0, 2.0]))
    assert np.array_equal(np.asarray(M[0]).T, X) and np.array_equal(np.asarray(M[1]).T, Y)


def test_sincos_pairing_keeps_every_bit(toy):
    """The library's sin/cos (paired into glibc's sincos by gcc) equal CasADi's VM (std::sin, std::cos)."""
    f, lib = toy
    n = 20000
    rng = np.random.default_rng(3)
    x = np.column_stack([rng.uniform(-50, 50, n), rng.uniform(-1e3, 1e3, n)])
    t = rng.uniform(-1e4, 1e4, n)
    X, Y = np.empty((n, 2)), np.empty((n, 3))
    lib.drive("toy_step", n, [(x, True), (t, True), (np.array([1.0, 1.0]), False)], [X, Y])
    M = f.map(n)(x.T, t[None, :], np.array([1.0, 1.0]))
    assert np.array_equal(np.asarray(M[0]).T, X) and np.array_equal(np.asarray(M[1]).T, Y)


@pytest.mark.parametrize("case, message", [
    ("none", "input 2: expected an array"),
    ("short", "input 1: expected 5 numbers"),
    ("int", "input 0: expected a C-contiguous float64 array"),
    ("n", "n: expected an integer >= 1"),
    ("count", "expected 3 inputs and 2 outputs"),
])
def test_driver_refuses_what_does_not_fit(toy, case, message):
    _, lib = toy
    x0, t, g, X, Y = np.zeros(2), np.zeros(5), np.zeros(2), np.empty((5, 2)), np.empty((5, 3))
    ins = [(x0, True), (t, True), (g, False)]
    n = 5
    if case == "none":
        ins[2] = None
    elif case == "short":
        ins[1] = (np.zeros(4), True)
    elif case == "int":
        ins[0] = (np.zeros(2, dtype=np.int64), True)
    elif case == "n":
        n = 0
    elif case == "count":
        ins = ins[:2]
    with pytest.raises(ConfigError, match=message):
        lib.drive("toy_step", n, ins, [X, Y], acc=(0, 0))


def test_input_tests_removed_only_when_safe():
    gen = "a0=arg[0]? arg[0][2] : 0;\n  a1=arg[12]? arg[12][0] : 0;\n  res[0][0]=a0;"
    assert without_input_tests(gen) == "a0=arg[0][2];\n  a1=arg[12][0];\n  res[0][0]=a0;"
    # a call inside the generated code that passes a NULL input: its callee needs the tests
    unsafe = gen + "\n  arg1[3]=0;\n  if (casadi_f1(arg1, res1, iw, w, 0)) return 1;"
    assert without_input_tests(unsafe) == unsafe
    # a NULL *output* (an unused result) is fine
    fine = gen + "\n  res1[1]=0;"
    assert "? arg" not in without_input_tests(fine)
