"""The error model: the derivation of (16)-(19) against the controller's own error signals."""

import numpy as np

from casmm.model import reduced_functions
from casmm.scenario import Scenario
from casmm.theory import gain_inputs
from casmm.control.gains import GAIN_LAYOUT, Gains, gain_vector
from tests.helpers import SEED


def test_error_state_round_trip(paper_run, paper_model):
    """z from the controller's own robust_error_signals, inverted by the error model, gives back u and u'."""
    sc, g, run, region = paper_run
    em, gv, p, scales = paper_model
    red = reduced_functions(sc.surface)
    for i in (0, 1500, 5000, 11000):
        z = np.asarray(em.z_of_state(run.t[i], run.q[i], run.nu[i], run.e0[i], gv, p)).ravel()
        out = em.parts(run.t[i], z, run.q[i], gv, p, scales)
        u = np.asarray(red.u(run.q[i], p)).ravel()
        ud = np.asarray(red.udot(run.q[i], run.nu[i], p)).ravel()
        assert np.allclose(np.asarray(out[4]).ravel(), u, atol=1e-13)      # u_target = u_d - e0'
        assert np.allclose(np.asarray(out[5]).ravel(), ud, atol=1e-12)     # u' = u_d' - e0''


def test_Ntil_vanishes_at_z_zero_for_every_configuration(paper_run, paper_model):
    sc, g, run, region = paper_run
    em, gv, p, scales = paper_model
    rng = np.random.default_rng(SEED)
    t = rng.uniform(0, 12, 50)
    q = region.sample(t, rng)
    out = em.parts.map(50)(t[None, :], np.zeros((9, 50)), q, gv, p, scales)
    Nd = np.linalg.norm(np.asarray(out[1]), axis=0)
    # exact cancellation up to round-off of O(|N_d|) terms
    assert np.abs(np.asarray(out[0])).max() <= 1e-12 * max(1.0, Nd.max())


def test_gain_inputs_follow_the_layout_and_the_scenario_scales():
    g = Gains(k=(1, 2, 3), alpha1=(4, 5, 6), alpha2=(7, 8, 9), K_lambda=(10,))
    sc = Scenario.paper(2)
    gv, p, scales = gain_inputs(g, None, sc)
    assert np.array_equal(gv, gain_vector(g)) and gv.tolist() == list(range(1, 11))
    assert gv.size == sum(n for _, n in GAIN_LAYOUT["robust"])
    assert scales.tolist() == [sc.disturbance.ext_scale, sc.disturbance.unc_scale]


def test_initial_z_is_the_controllers_error_at_t0():
    """initial_z (the cheap Function, no ErrorModel build) gives e0 = 0, e1 = u_d(0) - u(q0) and r of (17)."""
    from casmm.scenario import trajectory_function
    from casmm.theory.error_model import initial_z

    sc = Scenario.paper(1)
    g = Gains(k=(300, 300, 300), alpha1=(1.0, 2.0, 3.0), alpha2=(3.0, 4.0, 5.0), K_lambda=(1.1,))
    red, p = reduced_functions(sc.surface), gain_inputs(g, None, sc)[1]
    ref = dict(zip(("X_d", "Xdot_d", "Xddot_d", "u_d", "udot_d"), trajectory_function(sc.trajectory, sc.surface)(0.0)))
    q0, nu0 = sc.initial.q0, np.asarray(sc.initial.nu0)
    e0dot = np.asarray(ref["u_d"]).ravel() - np.asarray(red.u(q0, p)).ravel()
    e0ddot = np.asarray(ref["udot_d"]).ravel() - np.asarray(red.udot(q0, nu0, p)).ravel()
    a1, a2 = np.asarray(g.alpha1), np.asarray(g.alpha2)
    z = initial_z(g, sc)
    assert np.array_equal(z[0:3], np.zeros(3))
    np.testing.assert_allclose(z[3:6], e0dot, rtol=0, atol=1e-15)
    np.testing.assert_allclose(z[6:9], e0ddot + a1 * e0dot + a2 * e0dot, rtol=1e-14, atol=1e-15)
