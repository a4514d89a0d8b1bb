"""RK4 sub-steps, the onset projection, RK4's stability factor and the divergence test.

Known answers first: classic RK4 on ``x' = A x`` is exactly ``x1 = R(hA) x0`` with
``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``, and it integrates ``x' = t^3`` without error
(Simpson's rule). The comparisons are of two evaluation orders of the same polynomial in double
precision, so ROUNDOFF = 1e-13 relative (a few hundred ulp) is ample, while a wrong coefficient
(an error of order ``|hA|^4 / 24 ~ 1e-2`` here) fails by eleven orders of magnitude.
"""

import casadi as ca
import numpy as np
import pytest

from casmm.loop import (DIVERGENCE_LIMIT, RK4_REAL_LIMIT, diverged_rows, first_divergence, make_plant,
                        onset_projection, rk4_stability_factor, rk4_substeps)
from casmm.params import RobotParams
from casmm.scenario import Scenario

ROUNDOFF = 1e-13

A = np.array([[-1.3, 0.7], [-0.4, -0.2]])


def _R(Z):
    """RK4's stability polynomial of a matrix argument."""
    eye = np.eye(Z.shape[0])
    return eye + Z + Z @ Z / 2 + Z @ Z @ Z / 6 + Z @ Z @ Z @ Z / 24


@pytest.mark.parametrize("h,n", [(0.5, 1), (0.25, 3), (1.0, 2)])
def test_linear_ode_is_the_rk4_polynomial(h, n):
    x0 = np.array([0.3, -1.1])
    x, _ = rk4_substeps(lambda x, t: (A @ x,), x0, 0.0, h, n)
    exact = np.linalg.matrix_power(_R(h * A), n) @ x0
    np.testing.assert_allclose(x, exact, rtol=ROUNDOFF, atol=0)
    # and not the exponential: RK4's local error is O(h^5), visible at these steps
    ev, V = np.linalg.eig(n * h * A)
    assert np.abs(x - (V @ np.diag(np.exp(ev)) @ np.linalg.inv(V)).real @ x0).max() > 1e-6


def test_cubic_quadrature_is_exact():
    """x' = t^3 from 0: x(1) = 1/4 exactly (RK4 reduces to Simpson's rule on a quadrature)."""
    x, _ = rk4_substeps(lambda x, t: (t ** 3,), 0.0, 0.0, 0.5, 2)
    assert x == pytest.approx(0.25, rel=ROUNDOFF, abs=0)


def test_stability_factor_is_the_helper_on_the_test_equation():
    """|R(z)| from rk4_stability_factor == one RK4 step of x' = z x with h = 1."""
    for z in (-0.5, -2.0 + 1.0j, -2.785, 0.3j, -3.5):
        x, _ = rk4_substeps(lambda x, t: (z * x,), 1.0 + 0j, 0.0, 1.0, 1)
        assert float(rk4_stability_factor(z)) == pytest.approx(abs(x), rel=ROUNDOFF)
    assert rk4_stability_factor(-RK4_REAL_LIMIT) == pytest.approx(1.0, abs=1e-9)
    assert rk4_stability_factor(-RK4_REAL_LIMIT * 1.001) > 1.0 > rk4_stability_factor(-RK4_REAL_LIMIT * 0.999)


def test_extra_outputs_and_stage_inputs():
    """The extra outputs are those of the very first stage call; ``inputs`` feeds start/mid/end."""
    calls = []

    def stage(x, t, tag):
        calls.append((t, tag))
        return 0.0 * x, ("first" if not calls[:-1] else "later"), t

    def inputs(i, ti):
        return (f"s{i}",), (f"m{i}",), (f"e{i}",)

    _, extra = rk4_substeps(stage, 1.0, 2.0, 0.5, 2, inputs)
    assert extra == ("first", 2.0)
    assert calls == [(2.0, "s0"), (2.25, "m0"), (2.25, "m0"), (2.5, "e0"),
                     (2.5, "s1"), (2.75, "m1"), (2.75, "m1"), (3.0, "e1")]


def test_symbolic_step_equals_numeric():
    """Over a CasADi Function stage on MX (how the loops call it) the result is the numeric one."""
    x, t = ca.SX.sym("x", 2), ca.SX.sym("t")
    f = ca.Function("f", [x, t], [ca.DM(A) @ x + ca.vertcat(ca.sin(t), 0), t])
    X, T, H = ca.MX.sym("x", 2), ca.MX.sym("t"), ca.MX.sym("h")
    Xn, (first,) = rk4_substeps(f, X, T, H, 3)
    step = ca.Function("step", [X, T, H], [Xn, first])
    x0 = np.array([0.3, -1.1])
    num, (t_first,) = rk4_substeps(lambda x, t: (A @ x + np.array([np.sin(t), 0.0]), t), x0, 0.2, 0.1, 3)
    sym, sym_first = step(x0, 0.2, 0.1)
    np.testing.assert_allclose(np.asarray(sym).ravel(), num, rtol=ROUNDOFF)
    assert float(sym_first) == t_first == 0.2


@pytest.mark.parametrize("fidelity", ["task", "joint"])
def test_onset_projection_puts_the_tip_on_the_wall_only_at_onset(fidelity):
    """A state 5 mm off the wall with a normal velocity: projected onto ``u2 = 0, u2' = 0``."""
    sc = Scenario.paper(1)
    plant = make_plant(fidelity, sc.surface)
    p = RobotParams.paper().vector()
    f = onset_projection(plant, bilateral=True)
    x = plant.initial_state(sc.initial.q0, np.asarray(sc.initial.nu0), p)
    for _ in range(3):  # from the start pose (1.15 m away) onto the wall
        x = np.asarray(f(1, x, p)).ravel()
    x[0] += 0.005
    x[7:] = np.linspace(0.1, 0.3, plant.n_x - 7)
    gap0, vn0 = (float(v) for v in plant.gap(ca.DM(x), p))
    assert np.array_equal(np.asarray(f(0, x, p)).ravel(), x)
    projected = np.asarray(f(1, x, p)).ravel()
    gap, vn = (float(v) for v in plant.gap(ca.DM(projected), p))
    assert abs(gap0) > 1e-3 and abs(vn0) > 1e-2
    assert abs(gap) < 1e-12          # Newton on a smooth map from 5 mm: quadratic, to round-off
    assert abs(vn) < 1e-12           # bilateral: the normal velocity removed by the impulse


def test_divergence_test():
    X = np.zeros((6, 3))
    assert first_divergence(X) is None and not diverged_rows(X).any()
    X[4, 1] = 2 * DIVERGENCE_LIMIT
    X[5, 0] = np.nan
    assert diverged_rows(X).tolist() == [False] * 4 + [True, True]
    assert first_divergence(X) == 4
    Y = np.zeros((6, 2))
    Y[2, 1] = np.inf
    assert first_divergence(X, Y) == 2
    X[4, 1] = DIVERGENCE_LIMIT                          # the limit itself is still bounded
    assert first_divergence(X) == 5
