"""The null-space term in the theory (casmm.theory.null_space, docs/theory.md "Null space").

Proved statements are checked pointwise at seeded random states (to round-off); the decay along a
run is checked on *simulated* runs of the joint plant (to the integration error of RK4 at 1 ms).
"""

import casadi as ca
import numpy as np
import pytest

from casmm.compiled import compiler_available
from casmm.control import make_controller
from casmm.control.function import controller_function
from casmm.control.null_space import with_null_space
from casmm.loop import ClosedLoop, SimOptions
from casmm.model import model_functions, reduced_functions
from casmm.params import RobotParams
from casmm.scenario import Scenario
from casmm.theory.null_space import (decay_bound, joint_velocity_loop_path, null_direction, null_space_trace,
                                     reduced_model_force_function, rest_decay_residual)
from casmm.theory.sampled_data import velocity_loop_rate_limit
from tests.helpers import random_states

BACKEND = "compiled" if compiler_available() else "vm"
EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def runs():
    """The robust law on the joint plant, condition 1, with and without ``damp`` (simulated)."""
    sc = Scenario.paper(1)
    out = {}
    for mode in ("damp", "off"):
        res = ClosedLoop(with_null_space(make_controller("robust"), mode), sc, SimOptions(plant="joint")).run(BACKEND)
        out[mode] = (res, null_space_trace(res, sc, mode))
    return out


def test_null_direction_is_a_unit_null_vector(rng):
    f = model_functions()
    p = RobotParams.paper().vector()
    q = ca.SX.sym("q", 5)
    n_fn = ca.Function("n", [q], [null_direction(f.J_jt(q, p))])
    for qq, _ in random_states(rng, 50):
        n = np.asarray(n_fn(qq)).ravel()
        J = np.asarray(f.J_jt(qq, p))
        assert abs(np.linalg.norm(n) - 1) < 10 * EPS
        assert np.linalg.norm(J @ n) < 100 * EPS * np.linalg.norm(J, 2)


@pytest.mark.parametrize("name", ["robust", "model-based"])
def test_the_laws_torque_has_no_null_component(rng, name):
    """``n^T tau = 0`` for both laws (``tau = J^T T^-T F``): why the identity has no task-law term."""
    ctrl = make_controller(name)
    F = controller_function(ctrl, Scenario.paper(1))
    f = model_functions()
    p = RobotParams.paper().vector()
    g = ctrl.gain_vector()
    for q, nu in random_states(rng, 50):
        t, xc, lam, c = rng.uniform(0, 12), rng.normal(size=ctrl.n_xc), rng.uniform(0, 5), float(rng.integers(2))
        tau = np.asarray(F(t, q, nu, xc, lam, c, g, p)[0]).ravel()
        n = np.linalg.svd(np.asarray(f.J_jt(q, p)))[2][-1]
        assert abs(n @ tau) <= 1e3 * EPS * np.linalg.norm(tau) + 1e-12   # O(eps) of the torque's own size


def test_exact_decay_at_rest_with_the_exact_model(rng):
    """Proved: ``V_ns' = -2 k V_ns - sigma n^T N_j`` when ``J nu = 0`` and the model is exact.

    The residual is round-off in sums of terms of size ``|V_ns'|`` (~1 W at sigma ~ 2 rad/s; measured
    ~1e-16): 1e-10 relative leaves six orders of margin.
    """
    checked = 0
    for q, _ in random_states(rng, 50):
        sigma = rng.uniform(0.3, 3.0) * rng.choice([-1, 1])
        res, scale = rest_decay_residual(q, sigma, k_ns=5.0)
        assert abs(res) <= 1e-10 * (scale + 1.0)
        checked += scale > 1e-3                        # the identity is not trivially 0 = 0
    assert checked > 40


def test_null_momentum_identity_along_a_simulated_run(runs):
    """``p_n' = -k p^_n + w`` along the run: Simpson's rule over two samples closes to its error.

    Simpson's error is ``h^5/90 |p_n^(5)|``: 1e-10 relative where the motion is smooth; larger only in
    the first 20 ms (the law's initial torque step) and at the two contact switches (the force jumps).
    """
    for mode in ("damp", "off"):
        res, tr = runs[mode]
        h, p, R = res.dt, tr["p_n"], tr["p_n_dot"]
        resid = np.abs((p[2:] - p[:-2]) - h / 3 * (R[:-2] + 4 * R[1:-1] + R[2:])) / (2 * h * np.abs(R).max())
        smooth = np.ones(len(resid), bool)
        smooth[:20] = False
        for k in np.flatnonzero(np.diff(res.contact) != 0):
            smooth[max(0, k - 3):k + 3] = False
        assert np.median(resid[smooth]) < 1e-8
        assert resid[smooth].max() < 1e-4
        # a wrong identity (say, without the term) would leave a residual of the term's own size
        if mode == "damp":
            wrong = R + tr["k_ns"] * tr["p_hat"]
            bad = np.abs((p[2:] - p[:-2]) - h / 3 * (wrong[:-2] + 4 * wrong[1:-1] + wrong[2:]))
            bad /= 2 * h * np.abs(R).max()
            assert np.median(bad[smooth]) > 1e3 * np.median(resid[smooth])


def test_null_momentum_stays_within_its_iss_bound(runs):
    """Simulated: ``|p_n(t)| <= e^{-k t}|p_n(0)| + int e^{-k(t-s)}|delta|`` (proved) on both runs; with
    the term the null momentum is ``delta`` filtered at ``1/k`` instead of integrated."""
    for mode in ("damp", "off"):
        _, tr = runs[mode]
        b = decay_bound(tr)
        assert np.all(np.abs(tr["p_n"]) <= b * (1 + 1e-12))
    _, d = runs["damp"]
    _, o = runs["off"]
    late = d["t"] >= 1.0
    assert np.abs(d["p_n"][late]).max() <= np.abs(d["delta"][late]).max() / d["k_ns"]   # ultimate bound sup|delta|/k
    assert np.abs(o["p_n"][late]).max() > 5 * np.abs(d["p_n"][late]).max()
    assert o["V_ns"][late].max() > 50 * d["V_ns"][late].max()
    # V_ns' from the identity matches the simulated V_ns (central differences, smooth samples)
    fd = (d["V_ns"][2:] - d["V_ns"][:-2]) / (2 * (d["t"][1] - d["t"][0]))
    assert np.median(np.abs(fd - d["V_ns_dot"][1:-1])) < 1e-6 * np.abs(d["V_ns_dot"]).max()


def test_the_term_on_the_reduced_model_is_a_dissipative_task_force(rng):
    """On (14) the term is ``-k D^T M D X'`` (D = J^+ - J_bar): equal to ``B_T tau_ns``, ``X'^T F <= 0``,
    and not zero in general (so Theorem 1 does not cover it by construction)."""
    F = reduced_model_force_function()
    f = model_functions()
    p = RobotParams.paper().vector()
    nonzero = 0
    for q, nu in random_states(rng, 50):
        F_ns, F_cf = (np.asarray(v).ravel() for v in F(q, nu, p, 5.0))
        scale = np.linalg.norm(F_cf) + np.linalg.norm(np.asarray(f.M_j(q, p)), 2) * np.linalg.norm(nu)
        assert np.linalg.norm(F_ns - F_cf) <= 1e6 * EPS * scale       # two solves with cond(M_j) <= 1e4
        Xd = np.asarray(f.J_jt(q, p)) @ nu
        assert Xd @ F_ns <= 1e6 * EPS * scale * np.linalg.norm(Xd)
        nonzero += np.linalg.norm(F_ns) > 1e-6 * scale
    assert nonzero > 40


def test_joint_plant_is_lighter_in_the_task_than_the_reduced_model(rng):
    """Proved: ``T^T (J M^-1 J^T)^-1 T <= M_ST`` (Loewner), so the joint plant needs at least (14)'s rate."""
    f, red = model_functions(), reduced_functions(Scenario.paper(1).surface)
    p = RobotParams.paper().vector()
    for q, _ in random_states(rng, 50):
        J, M, T = np.asarray(f.J_jt(q, p)), np.asarray(f.M_j(q, p)), np.asarray(red.T(q, p))
        M_eff = T.T @ np.linalg.inv(J @ np.linalg.solve(M, J.T)) @ T
        M_ST = np.asarray(red.M_ST(q, p))
        gap = np.linalg.eigvalsh(0.5 * (M_ST - M_eff + (M_ST - M_eff).T))
        assert gap.min() >= -1e-9 * np.linalg.norm(M_ST, 2)


def test_joint_rate_limit_is_above_1khz_with_the_term(runs):
    """Derived: along the damped run the held-torque velocity loop needs ``lambda_max / 2`` ~ 1261 Hz
    (condition 1; the reduced model along the same path needs 804 Hz): the term cannot lower it."""
    res, _ = runs["damp"]
    path = joint_velocity_loop_path(res, Scenario.paper(1), every=10)
    lam, _ = velocity_loop_rate_limit(path, make_controller("robust").gains.k)
    assert 1000.0 < lam / 2 < 1400.0


def test_model_based_condition_2_x_error_follows_the_model_error_it_sees():
    """Why the spinning run tracks x better (docs/control.md "Null space"), simulated: the model-based
    law's RMSE_x (accrued in free motion; x is the wall normal in contact) scales with the rms of the
    task acceleration its nominal model misses along X^w in free motion, which the spinning
    configuration path happens to make smaller (off / damp: 0.63 for both)."""
    from casmm.theory.null_space import model_error_acceleration

    sc = Scenario.paper(2)
    out = {}
    for mode in ("off", "damp"):
        res = ClosedLoop(with_null_space(make_controller("model-based"), mode), sc,
                         SimOptions(plant="joint", substeps=2)).run(BACKEND)
        out[mode] = (res.metrics()["rmse_x"], model_error_acceleration(res, sc)["rms_free"][0])
    rmse_ratio = out["off"][0] / out["damp"][0]
    accel_ratio = out["off"][1] / out["damp"][1]
    assert rmse_ratio < 0.7 and accel_ratio == pytest.approx(rmse_ratio, rel=0.05)
