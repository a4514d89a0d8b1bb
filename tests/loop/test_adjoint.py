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
from casmm.loop.adjoint import horizon_adjoint, interleave_seeds, step_vjp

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


@pytest.mark.parametrize("n_dir", [1, 2])
def test_toy_horizon_adjoint_equals_reverse_mode(n_dir):
    step, N = _toy_step(), 37
    ref = _toy_reference(step, N, n_dir)
    x0, U, p = np.array([0.3, -0.2]), np.sin(np.arange(N) / 5.0)[None, :], np.array([2.0, 0.5])
    g_xp, g_u, X, Y, Z, Yb, Zb = [np.asarray(v) for v in ref(x0, U, p)]
    back = horizon_adjoint(step, N, ("u", "p"), n_dir=n_dir, constant=("p",))
    states = np.c_[x0, X[:, :N - 1]]
    ybar = interleave_seeds(*[ca.DM(Yb[2 * i:2 * i + 2, :]) for i in range(n_dir)])
    zbar = interleave_seeds(*[ca.DM(Zb[i:i + 1, :]) for i in range(n_dir)])
    lam0, adj_u, adj_p = [np.asarray(v) for v in back(states, U, p, ybar, zbar)]
    for d in range(n_dir):
        got = np.r_[lam0[:, d], adj_p[:, d::n_dir].sum(axis=1)]
        want = g_xp[4 * d:4 * d + 4, 0]
        assert np.allclose(got, want, rtol=0, atol=RTOL * np.abs(want).max()), (d, got, want)
        # a per-step input's adjoint is its own gradient, step by step
        assert np.allclose(adj_u[0, d::n_dir], g_u[d], rtol=0, atol=RTOL * np.abs(g_u[d]).max())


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
