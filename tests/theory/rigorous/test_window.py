"""The window certificate next to its own gains' run (casmm/theory/rigorous/window.py): the stiff
integrator agrees with the simulator, and the proved bound holds on the simulated motion."""

from __future__ import annotations

import numpy as np
import pytest

from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.loop import SimOptions
from casmm.scenario import Scenario
from casmm.theory.rigorous.window import stiff_run, window_statement
from casmm.theory.runs import reference_run

STIFF = Gains(k=(1e9, 1e9, 1e9), alpha1=(1.0, 1.0, 1.0), alpha2=(3.0, 3.0, 3.0), K_lambda=(12250.0,))


def test_stiff_run_converges_to_what_rk4_converges_to():
    """Two integrators of the same closed-loop rhs: Radau (tolerance 1e-10) against RK4 at 1 ms and 0.25 ms.
    RK4's error falls like h^4 (measured: 9.7e-6 rad at 1 ms, 3.1e-8 at 0.25 ms against Radau, 1/315), so
    Radau must sit within 1/64 of RK4's own 1 ms error of the 0.25 ms run (a factor 4 for the pre-asymptotic
    regime), on the 50 ms of the paper gains' start."""
    sc, g = Scenario.paper(1), Gains.paper()
    r = stiff_run(g, sc, 0.05, n_out=51)
    q1 = np.asarray(reference_run(g, sc).q)[:51]
    q4 = np.asarray(reference_run(g, sc, SimOptions(substeps=4)).q)[:51]
    rk4_err = np.abs(q1 - q4).max()
    assert 1e-7 < rk4_err < 1e-4                    # the comparison is not vacuous
    assert np.abs(q4 - r["q"]).max() <= rk4_err / 64
    assert r["u_err"][-1] < r["u_err"][0]           # the paper gains reduce the 0.26 m initial error


def test_stiff_run_refuses_a_window_into_the_contact_phase():
    sc = Scenario.paper(1)
    with pytest.raises(ConfigError, match=r"t_end: expected 0 < t_end < T1"):
        stiff_run(Gains.paper(), sc, float(sc.trajectory.T1) + 0.1)


def test_proved_window_bound_holds_on_the_gains_own_motion():
    """k = 1e9 (RK4 at 1 ms cannot run it): the analytic certificate is proved on a 1 ms window around the
    gains' own Radau run, and its bound eps1 exp(-eps2 t) + eps3 lies above the simulated ||u_d - u||
    (it must: the run is a motion in the tube, which the check confirms)."""
    w = window_statement(STIFF, Scenario.paper(1), window=0.001, delta=1e-4, budget=30)
    c = w["certificate"]
    assert c.rigorous and c.valid and not c.failed
    assert w["inside"] == 1.0
    assert np.all(w["bound"] >= w["u_err"])
    assert w["ratio_min"] == pytest.approx(np.min(w["bound"] / w["u_err"]), rel=1e-15) and w["ratio_min"] > 1.0
