"""The discrete adjoint of a horizon (casmm.loop.adjoint) against CasADi's reverse mode.

Both compute the same derivative in a different order of operations, so they agree to round-off:
the tolerance 1e-12 relative to the gradient's largest entry is ~1e4 eps, room for the sums of a
few hundred per-step terms of mixed sign. The loop's own objective is checked the same way in
tests/theory/test_synthesis_sampled.py.
"""

import casadi as ca
import numpy as np
import pytest

from casmm.errors import ConfigError
from casmm.loop.adjoint import active_rows, horizon_adjoint, interleave_seeds, step_vjp

RTOL = 1e-12


def _toy_step():
    """A nonlinear 2-state step with a per-step input u, a constant parameter p and two outputs."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("p", 2)
    x_next = ca.vertcat(x[0] + 0.1 * x[1], x[1] + 0.1 * (-p[0] * ca.sin(x[0]) - p[1] * x[1] + u))
    y = ca.vertcat(x[0] ** 2, ca.cos(x[1]) * p[0])
    return ca.Function("toy", [x, u, p], [x_next, y, ca.tanh(u * x[0])], ["x", "u", "p"], ["x_next", "y", "z"])


def _toy_reference(step, N, n_dir):
    """The gradients of n_dir scalar objectives of the horizon by CasADi's reverse mode, and the
    objectives' gradients with respect to the outputs (the adjoint's seeds)."""
    x0, U, p = ca.MX.sym("x0", 2), ca.MX.sym("U", 1, N), ca.MX.sym("p", 2)
    Ys, Zs = ca.MX.sym("Y", 2, N), ca.MX.sym("Z", 1, N)
    objs = [ca.sumsqr(Ys) + ca.sum2(Zs), ca.sum2(Ys[1, :] * Zs)][:n_dir]
    phi = ca.Function("phi", [Ys, Zs], [ca.vertcat(*objs), ca.vertcat(*[ca.gradient(o, Ys) for o in objs]),
                                        ca.vertcat(*[ca.gradient(o, Zs) for o in objs])])
    X, Y, Z = step.mapaccum(N)(x0, U, p)
    J, Yb, Zb = phi(Y, Z)
    grads = [ca.vertcat(ca.gradient(J[d], x0), ca.gradient(J[d], p)) for d in range(n_dir)]
    return ca.Function("ref", [x0, U, p], [ca.vertcat(*grads), ca.vertcat(*[ca.gradient(J[d], U) for d in range(n_dir)]),
                                           X, Y, Z, Yb, Zb])


@pytest.mark.parametrize("n_dir, N", [(1, 37), (2, 37), (1, 1), (2, 2), (1, 16)])
def test_toy_horizon_adjoint_equals_reverse_mode(n_dir, N):
    """N = 37 sweeps chunks of 7 steps and a last one of 2; 16 is 4 whole chunks of 4; 1 and 2 are
    the smallest horizons."""
    step = _toy_step()
    ref = _toy_reference(step, N, n_dir)
    x0, U, p = np.array([0.3, -0.2]), np.sin(np.arange(N) / 5.0)[None, :], np.array([2.0, 0.5])
    g_xp, g_u, X, Y, Z, Yb, Zb = [np.asarray(v) for v in ref(x0, U, p)]
    back = horizon_adjoint(step, N, ("u", "p"), n_dir=n_dir, constant=("p",))
    ybar = interleave_seeds(*[ca.DM(Yb[2 * i:2 * i + 2, :]) for i in range(n_dir)])
    zbar = interleave_seeds(*[ca.DM(Zb[i:i + 1, :]) for i in range(n_dir)])
    lam0, adj_u, adj_p = [np.asarray(v) for v in back(x0, X, U, p, ybar, zbar)]
    for d in range(n_dir):
        # p is constant: its adjoint is the gradient itself, summed during the sweep
        got = np.r_[lam0[:, d], adj_p[:, d]]
        want = g_xp[4 * d:4 * d + 4, 0]
        assert np.allclose(got, want, rtol=0, atol=RTOL * np.abs(want).max()), (d, got, want)
        # a per-step input's adjoint is its own gradient, step by step
        assert np.allclose(adj_u[0, d::n_dir], g_u[d], rtol=0, atol=RTOL * np.abs(g_u[d]).max())


def _timed_step(m=3):
    """A step whose output y has a row only the time input reaches (a reference) and a parameter p of
    size m held constant."""
    x, t, p = ca.SX.sym("x", 2), ca.SX.sym("t"), ca.SX.sym("p", m)
    x_next = ca.vertcat(x[0] + 0.1 * x[1], x[1] - 0.1 * (ca.sin(x[0]) + ca.sum1(p) * x[1]) + 0.01 * ca.cos(t))
    y = ca.vertcat(x[0] * x[1], ca.sin(3 * t), p[0] * x[1] ** 2)
    return ca.Function("timed", [x, t, p], [x_next, y], ["x", "t", "p"], ["x_next", "y"])


def test_active_rows_leave_out_what_the_state_does_not_reach():
    step = _timed_step()
    assert active_rows(step, "y") == [0, 2]
    assert active_rows(step, "y", ("p",)) == [0, 2]
    assert active_rows(step, "y", ("t",)) == [0, 1, 2]
    assert active_rows(step, "x_next") == [0, 1]


def test_seeding_only_the_reached_rows_gives_the_same_gradient():
    """The sweep with y's reference row left out equals the sweep seeding every row (that row's
    vector-Jacobian product is zero): same operations on the rows that remain, so equal to round-off."""
    step, N = _timed_step(), 23
    x0, t, p = np.array([0.2, 0.1]), 0.01 * np.arange(N)[None, :], np.array([0.5, 0.3, 0.2])
    X, Y = [np.asarray(v) for v in step.mapaccum(N)(x0, t, p)]
    ybar = np.cos(np.arange(3 * N)).reshape(3, N)           # a nonzero seed on every row
    full = horizon_adjoint(step, N, ("p",), constant=("p",))
    cut = horizon_adjoint(step, N, ("p",), constant=("p",), rows={"y": active_rows(step, "y", ("p",))})
    assert cut.size_in(4) == (2, N) and full.size_in(4) == (3, N)
    a = [np.asarray(v) for v in full(x0, X, t, p, ybar)]
    b = [np.asarray(v) for v in cut(x0, X, t, p, ybar[[0, 2], :])]
    for u, v in zip(a, b):
        assert np.abs(u).max() > 0 and np.allclose(u, v, rtol=0, atol=RTOL * np.abs(u).max()), (u, v)


def test_a_constant_input_is_not_repeated_per_step():
    """A constant input enters every step by reference: the sweep's work vector holds no ``N`` copies
    of it (a mapaccum would repeat it to ``size x N``, here 40,000 numbers, and log every step's
    accumulator, 204 x 400 more)."""
    m, N = 200, 400
    back = horizon_adjoint(_timed_step(m), N, ("p",), constant=("p",))
    assert back.sz_w() < m * N / 10, back.sz_w()
    assert back.size_out(1) == (m, 1)       # the summed gradient, not per-step adjoints


def test_step_vjp_is_one_reverse_sweep():
    """All adjoints come from one sweep: fewer operations than one sweep per input would need."""
    step = _toy_step()
    joint = step_vjp(step, ("u", "p")).n_instructions()
    single = step_vjp(step, ("p",)).n_instructions()
    assert joint < single + step_vjp(step, ("u",)).n_instructions() - step.n_instructions()


def test_bad_arguments_are_named():
    step = _toy_step()
    with pytest.raises(ConfigError, match="wrt"):
        step_vjp(step, ("q",))
    with pytest.raises(ConfigError, match="n_dir"):
        step_vjp(step, ("u",), n_dir=0)
    with pytest.raises(ConfigError, match="constant"):
        horizon_adjoint(step, 5, ("u",), constant=("x",))
    with pytest.raises(ConfigError, match="n_steps"):
        horizon_adjoint(step, 0, ("u",))
    with pytest.raises(ConfigError, match="rows: .*'w'"):
        horizon_adjoint(step, 5, ("u",), rows={"w": [0]})
    with pytest.raises(ConfigError, match=r"rows: y expects distinct row indices in \[0, 2\)"):
        step_vjp(step, ("u",), rows={"y": [0, 2]})
    with pytest.raises(ConfigError, match="rows: y expects"):
        step_vjp(step, ("u",), rows={"y": [1, 1]})
    with pytest.raises(ConfigError, match="rows: y expects a sequence"):
        step_vjp(step, ("u",), rows={"y": 1})
    with pytest.raises(ConfigError, match="output: 'w'"):
        active_rows(step, "w")
