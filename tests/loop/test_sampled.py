"""The sampled-data loop in Python: options, sensor models, divergence, result layout.

(The same loop against its generated C: tests/export/test_codegen.py.)
"""

import numpy as np
import pytest

from casmm.control import ModelBasedController, RobustController
from casmm.control.gains import Gains
from casmm.errors import ConfigError, DivergenceError
from casmm.loop import ClosedLoop, SampledLoop, plant_step_function, result_from_arrays
from casmm.loop.signals import LOOP_OUTPUTS, width
from casmm.scenario import Scenario


def test_bad_loop_options_name_the_option():
    sc = Scenario.paper(1)
    cases = [(dict(filter_tau=0.01), "filter_tau: a sensor filter needs delay >= 1"),
             (dict(delay=-1), "delay: expected an integer"),
             (dict(dt=7e-4), "dt: T3 = 12"),
             (dict(contact="soft"), "contact: expected one of"),
             (dict(contact="unilateral"), "contact: expected one of"),
             (dict(plant="rigid"), "plant: expected one of"),
             (dict(substeps=0), "substeps: expected an integer")]
    for kw, match in cases:
        with pytest.raises(ConfigError, match=match):
            SampledLoop(ModelBasedController(), sc, **kw)
    with pytest.raises(ConfigError, match="contact: expected one of"):
        plant_step_function("task", sc, contact="soft")
    with pytest.raises(ConfigError, match="backend: expected one of"):
        SampledLoop(ModelBasedController(), sc).horizon_function(10, "jit")


def test_rigid_is_the_old_word_for_scheduled():
    sc = Scenario.paper(1)
    a, b = SampledLoop(RobustController(), sc, contact="rigid"), SampledLoop(RobustController(), sc)
    assert a.contact == b.contact == "scheduled"
    assert a.step.serialize() == b.step.serialize()


def test_inputs_are_packed_as_in_the_continuous_loop():
    sc = Scenario.paper(2)
    lp, cl = SampledLoop(RobustController(), sc), ClosedLoop(RobustController(), sc)
    a, b = lp.inputs(gains=Gains(K_lambda=2.0)), cl.inputs(gains=Gains(K_lambda=2.0))
    for k in ("g", "p_ctrl", "p_plant", "scales"):
        assert np.array_equal(a[k], b[k]), k
    assert list(a) == ["dt", "g", "p_ctrl", "p_plant", "scales", "wall"]
    assert np.array_equal(a["scales"], [sc.disturbance.ext_scale, sc.disturbance.unc_scale])
    with pytest.raises(ConfigError, match="scales"):
        lp.inputs(scales=(1.0, 2.0, 3.0))


def test_delayed_and_filtered_force_measurement_follow_their_rules():
    """delay d: the controller sees lambda_h(k-d); filter: m(k) = (1-beta) m(k-1) + beta lambda_h(k-1)."""
    sc = Scenario.paper(1)
    for delay, tau_f in ((1, None), (2, None), (1, 0.02)):
        lp = SampledLoop(RobustController(), sc, delay=delay, filter_tau=tau_f)
        gains = Gains(K_lambda=0.5)  # within the one-sample limit K_lambda < 1
        res = lp.run(n_steps=60, t0=2.99, gains=gains)  # across the contact onset at 3 s
        lam_h, lam_m = res.lambda_h, res.lambda_meas
        assert np.abs(lam_h[20:]).max() > 0.1  # in contact, a real force
        if tau_f is None:
            assert np.array_equal(lam_m[delay:], lam_h[:-delay])
        else:
            beta = 1 - np.exp(-lp.dt / tau_f)
            # one multiply-add per sample in double: a few ulp of |m| ~ 1 N
            np.testing.assert_allclose(lam_m[1:], (1 - beta) * lam_m[:-1] + beta * lam_h[:-1], rtol=1e-14,
                                       atol=1e-15)


def test_divergence_is_an_error_or_recorded():
    """The paper's K_lambda = 12250 with a one-sample force delay blows up right after the onset."""
    lp = SampledLoop(RobustController(), Scenario.paper(1), delay=1)
    with pytest.raises(DivergenceError, match="sampled loop diverged at t = 3.0"), np.errstate(all="ignore"):
        lp.run(n_steps=40, t0=2.99)
    with np.errstate(all="ignore"):
        res = lp.run(n_steps=40, t0=2.99, check=False)
    k = res.provenance["diverged_at"]
    assert k is not None and 10 <= k < 40
    assert np.isfinite(res.x[:k]).all()


def test_result_from_arrays_layout():
    n = 5
    Y = np.arange(n * width(LOOP_OUTPUTS), dtype=float).reshape(n, -1)
    res = result_from_arrays(np.zeros((n, 3)), Y, 1e-3)
    assert np.array_equal(res.tau, Y[:, 1:5]) and res.t.shape == (n,)
    # the onset gap is the previous sample's end-of-step gap (before the projection)
    assert np.isnan(res.gap_before[0]) and np.array_equal(res.gap_before[1:], res.gap_end[:-1])
    assert np.array_equal(res.vn_before[1:], res.vn_end[:-1])


# ---------------------------------------------------------------- the null-space term at a sample rate (issue 12)

def _backend():
    from casmm.compiled import compiler_available

    return "compiled" if compiler_available() else "vm"


def _with_term(mode="damp"):
    from casmm.control.null_space import with_null_space

    return with_null_space(RobustController(), mode)


def _joint_sampled(condition, rate):
    """The robust law + the recommended null-space term on the joint plant at ``rate`` Hz, the plant at 10 kHz."""
    return SampledLoop(_with_term(), Scenario.paper(condition), plant="joint", dt=1.0 / rate,
                       substeps=max(1, int(round(1e4 / rate))))


def test_joint_plant_with_the_term_is_not_stable_at_1khz():
    """The derived limit (docs/control.md "Null space"): the held-torque velocity loop of the joint plant
    needs lambda_max/2 = 1261 Hz (condition 1) / 2144 Hz (condition 2); the term, decoupled from the
    task by construction, cannot lower it. At 1 kHz the run blows up after the contact release.

    "Blows up": the joint speed leaves its normal range (<= 21 rad/s) by more than two orders of
    magnitude after T2 = 9 s (free motion, lightest inertia) and not before. Whether the excursion
    then reaches the divergence limit (1e8) or the saturating geometry turns it back is decided by
    round-off (condition 1 did with the Christoffel form of C_j nu, peaking at 1.1e4 rad/s, and
    does not with the kinetic-energy form, peaking at 1.1e4 rad/s too), so the test asserts the
    instability, not the NaN."""
    for cond in (1, 2):
        with np.errstate(all="ignore"):
            res = _joint_sampled(cond, 1000).run(_backend(), check=False)
        k = res.provenance["diverged_at"]
        speed = np.abs(np.asarray(res.nu)).max(axis=1)
        t = np.asarray(res.t).ravel()
        assert np.nanmax(speed[t < 8.9]) < 25.0
        blown = ~(speed < 2.5e3)                              # NaN counts as blown up
        assert blown.any() and 8.9 < t[np.argmax(blown)] < 10.0
        assert k is None or 8.9 < k * 1e-3 < 10.0


def test_joint_plant_with_the_term_is_stable_above_the_derived_limit():
    """At 2.5 kHz (above 2144 Hz) both conditions run clean and track like the continuous loop."""
    from casmm.loop import SimOptions

    for cond in (1, 2):
        m = _joint_sampled(cond, 2500).run(_backend()).metrics()
        cont = ClosedLoop(_with_term(), Scenario.paper(cond), SimOptions(plant="joint", substeps=cond)).run(
            _backend()).metrics()
        assert m["heading_range"] <= 3.4 and m["heading_range"] == pytest.approx(cont["heading_range"], abs=1e-3)
        for key in ("rmse_x", "rmse_y", "rmse_z", "tec"):   # ZOH at 0.4 ms: <= 0.7 % from the continuous loop
            assert m[key] == pytest.approx(cont[key], rel=0.02), key
