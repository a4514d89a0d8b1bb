"""The linear-exact funnel: its linear form is the linear part of V' on the robot, and it says why it fails."""

import numpy as np

from casmm.control.gains import Gains
from casmm.scenario import Scenario
from casmm.theory import Certificate, ConfigurationRegion, ErrorSystem, certificate_linear_exact, initial_z, reference_run
from casmm.theory.certificates.funnel import center_configs, decrease_form
from tests.helpers import SEED


def test_phi_is_the_linear_part_of_Vdot_on_the_robot():
    """z'Phi z against the exact free-motion V' (even part in the amplitude, which cancels the forcing)."""
    sc = Scenario.paper(1)
    g = Gains(k=(300, 300, 300), alpha1=(1, 1, 1), alpha2=(3, 3, 3), K_lambda=(12250,))
    run = reference_run(g, sc)
    region = ConfigurationRegion.from_result(run, scenario=sc)
    sysm = ErrorSystem(g, sc, region)
    rng = np.random.default_rng(SEED)
    P = np.diag(rng.uniform(0.5, 2, 6))
    t = rng.uniform(0, 12, 20)
    zdir = rng.standard_normal((9, 20))
    eps = 1e-4
    q, ok = center_configs(g, sc, region, t, np.zeros((9, 20)), None)
    t, zdir, q = t[ok], zdir[:, ok], q[:, ok]
    em = sysm.em
    L = np.asarray(em.lin.map(t.size)(t[None, :], q, sysm.g, sysm.p, sysm.scales)[0]).reshape(3, t.size, 9)
    L = L.transpose(1, 0, 2)
    M0 = np.asarray(em.lin.map(t.size)(t[None, :], q, sysm.g, sysm.p, sysm.scales)[3]).reshape(3, t.size, 3)
    M0 = M0.transpose(1, 0, 2)
    quad = np.einsum("in,nij,jn->n", zdir, decrease_form(P, g, L, M0), zdir)
    vd = []
    for s in (eps, -eps):
        z = s * zdir
        zd, M, Md = sysm.dynamics(t, z, q)           # same q: the linear part is taken at fixed q
        xi, r = z[:6], z[6:]
        vd.append(np.einsum("in,ij,jn->n", xi, P, zd[:6]) + np.einsum("in,nij,jn->n", r, M, zd[6:])
                  + 0.5 * np.einsum("in,nij,jn->n", r, Md, r))
    even = 0.5 * (vd[0] + vd[1]) / eps ** 2
    # O(eps^2) relative truncation of the quartic remainder; 1e-3 leaves margin for |Phi| ~ 1e3
    assert np.allclose(even, quad, rtol=1e-3, atol=1e-3 * np.abs(quad).max())


def test_linear_exact_funnel_runs_and_reports_why():
    sc = Scenario.paper(1)
    g = Gains(k=(300, 300, 300), alpha1=(1, 1, 1), alpha2=(3, 3, 3), K_lambda=(12250,))
    run = reference_run(g, sc)
    region = ConfigurationRegion.from_result(run, scenario=sc)
    cert = certificate_linear_exact(g, sc, region, None, initial_z(g, sc), n_t=13, window=1.0, n_levels=10,
                                    n_dir=6, max_level_extensions=0)
    assert isinstance(cert, Certificate)
    assert cert.info["gamma_design"] > 0            # the linear part alone decreases on the LTV grid
    # the 0.15 m initial error puts V0 where the quadratic remainder dominates: the funnel leaves
    assert not cert.valid and "funnel" in cert.reason
