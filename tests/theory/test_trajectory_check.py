"""V and V' along a simulated run: the derived identity against the simulator, and the cross term."""

import numpy as np

from casmm.control.gains import Gains
from tests.theory.toys import DoubleIntegrator


def test_Vdot_identity_matches_the_simulator_rhs(check):
    """V' from the derived identity (18) equals V' through ClosedLoop.rhs, in free motion and in contact."""
    s = check.summary
    scale = s["Vdot_identity_residual"]["max_abs_Vdot"]
    # residual ~ 1e-11 at |V'| ~ 1e4: round-off of the Jacobian-vector products (relative 1e-12 is
    # 100x the machine epsilon times the ~10 accumulated terms)
    assert s["Vdot_identity_residual"]["free_max"] <= 1e-12 * scale
    assert s["Vdot_identity_residual"]["contact_max"] <= 1e-12 * scale


def test_cross_term_vanishes_off_contact_not_in_contact(check):
    ct = check.summary["cross_term"]
    assert ct["free_max_abs"] == 0.0
    assert ct["contact_max_abs"] > 1e-4          # measured 5e-3: (33)-(36) does not hold in contact
    # lambda_c - lambda_h = (1 + K) e_lambda equals (M u'' + h)_3 - k_3 r_3 (docs/theory.md)
    z = ct["lambda_c_minus_lambda_h_check"]
    assert z["max_abs_predicted_minus_simulated"] <= 1e-9 * max(1.0, z["max_abs_lambda_c_minus_lambda_h"])


def test_cross_term_known_answer_on_the_toy_wall():
    toy = DoubleIntegrator(m=1.0, D=0.3, with_wall=True, T=5.0, t_on=1.0, t_off=4.0, u0=(0.05, -0.05, 0.05))
    g = Gains(k=(60, 60, 60), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(100,))
    sim = toy.simulate(g)
    c = sim["contact"]
    r3 = sim["z"][:, 8]
    d3 = toy.disturbance(sim["t"])[2]
    expected = g.k[2] * r3 ** 2 - r3 * d3
    assert np.all(sim["cross"][~c] == 0.0)
    assert np.allclose(sim["cross"][c], expected[c], rtol=1e-10, atol=1e-14)
    assert np.abs(sim["cross"][c]).max() > 0     # e0_3 from the approach makes r_3 != 0 in contact
