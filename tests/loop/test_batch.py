"""BatchSimulator: N runs in one mapped Function give the numbers of N single ClosedLoop.run calls."""

import math

import casadi as ca

import numpy as np
import pytest

from casmm.compiled import compiler_available
from casmm.control import RobustController
from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.loop import BatchResult, BatchSimulator, ClosedLoop, compute_metrics, first_divergence
from casmm.loop.batch import FAST_FLAGS, METRIC_KEYS
from casmm.params import RobotParams
from casmm.scenario import Scenario

pytestmark = pytest.mark.skipif(not compiler_available(), reason="no C compiler")

# The default flags (DEFAULT_FLAGS: -O3, no fused multiply-adds) make the per-run library do the
# same operations on the same numbers as ClosedLoop.run's -O1 library: maxima, first-onset values
# and counts are the very numbers picked, and the sums over the 12,000 samples (RMSE, TV, TEC)
# differ only by the order of summation (step order here, pairwise in numpy): at most ~n * eps
# relative for n non-negative terms (12,000 * 2.2e-16 = 2.7e-12).
RTOL_EXACT_OPS = 1e-11
EXACT = {"max_force_err", "max_nonholonomic", "max_theta_contact", "max_penetration_free", "onset_gap",
         "onset_normal_velocity", "contact_start", "n_contact_switches", "min_lambda_contact", "peak_tauL",
         "peak_tauR", "peak_tau1", "peak_tau2", "peak_tau", "heading_range"}
# FAST_FLAGS also let gcc fuse multiply-adds: each changes a rounding by <= 1 ulp, and the stable
# closed loop keeps such perturbations near eps (measured <= 5e-13 relative after 12,000 steps);
# 1e-9 leaves margin. Round-off-sized metrics (max |A_v q'| ~ 3e-16, max |Theta| in contact
# ~ 1e-12) get an absolute 1e-12 (m, m/s) instead. Discrete ones stay exact.
RTOL, ATOL = 1e-9, 1e-12
DISCRETE = {"contact_start", "n_contact_switches"}


@pytest.fixture(scope="module")
def loop():
    return ClosedLoop(RobustController(), Scenario.paper(1))


@pytest.fixture(scope="module")
def sim(loop):
    return BatchSimulator(loop, threads=2)


def _same(batch_value, single_value, key, exact_ops=True):
    if math.isnan(single_value):
        return math.isnan(batch_value)
    if key in DISCRETE or (exact_ops and key in EXACT):
        return batch_value == single_value
    if exact_ops:
        return abs(batch_value - single_value) <= RTOL_EXACT_OPS * abs(single_value)
    return abs(batch_value - single_value) <= RTOL * abs(single_value) + ATOL


def test_batch_equals_single_runs(loop, sim):
    p = RobotParams.paper()
    heavy = RobotParams(**{**p.__dict__, "m_p": p.m_p * 1.3})
    gains = [Gains.paper(), Gains(k=(40.0, 30.0, 400.0)), Gains.paper()]
    x0 = np.tile(loop.initial_state(), (3, 1))
    x0[2, 0] += 0.01                                   # a different initial platform position
    scales = np.array([[0.5, 0.5], [8.0, 8.0], [2.0, 0.0]])
    res = sim.run(gains=gains, params_plant=[p, heavy, p], scales=scales, x0=x0, keep=[1])
    assert isinstance(res, BatchResult) and res.n == 3 and set(res.metrics) == set(METRIC_KEYS)
    assert np.isnan(res.diverged_at).all()
    for i in range(3):
        single = loop.run("compiled", gains=gains[i], params_plant=[p, heavy, p][i], scales=scales[i], x0=x0[i])
        m = compute_metrics(single)
        bad = {k: (res.metrics[k][i], m[k]) for k in METRIC_KEYS if not _same(res.metrics[k][i], m[k], k)}
        assert not bad, f"run {i}: {bad}"
        if i == 1:  # the kept trajectory is the single run, bit for bit
            kept = res.trajectories[1]
            assert np.array_equal(kept.x, single.x)
            assert all(np.array_equal(kept.data[k], single.data[k]) for k in single.data)
    assert set(res.trajectories) == {1}


def test_diverged_run_does_not_poison_the_others(loop, sim):
    g = loop.controller.gain_vector()
    unstable = g * 1e4                          # far outside RK4's stability region at dt = 1 ms
    res = sim.run(gains=np.stack([g, unstable, g]), keep=[1])
    assert np.isnan(res.diverged_at[[0, 2]]).all()
    k = first_divergence(res.trajectories[1].x)
    assert k is not None and res.diverged_at[1] == pytest.approx(k * loop.scenario.dt, abs=1e-12)
    assert all(np.isnan(res.metrics[key][1]) for key in METRIC_KEYS)
    single = compute_metrics(loop.run("compiled"))
    for key in METRIC_KEYS:
        assert _same(res.metrics[key][0], single[key], key) and res.metrics[key][0] == res.metrics[key][2]


def test_broadcast_and_defaults(loop, sim):
    one = sim.run()
    assert one.n == 1
    two = sim.run(scales=[0.5, 0.5], params_ctrl=[RobotParams.paper()] * 2)
    assert two.n == 2
    for key in METRIC_KEYS:
        assert two.metrics[key][0] == two.metrics[key][1] == one.metrics[key][0]


@pytest.mark.parametrize("kwargs, match", [
    ({"scales": np.ones((3, 2)), "gains": [Gains.paper()] * 2}, "N = 3"),
    ({"scales": np.ones((2, 3))}, "scales"),
    ({"gains": "fast"}, "gains"),
    ({"params_plant": np.ones(24)}, "params_plant"),
    ({"x0": np.full(15, np.nan)}, "x0"),
    ({"keep": [5]}, "keep"),
])
def test_bad_inputs_raise_config_error(sim, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        sim.inputs(**{k: v for k, v in kwargs.items() if k != "keep"}) if "keep" not in kwargs else sim.run(**kwargs)


def test_constructor_checks(loop):
    with pytest.raises(ConfigError, match="loop"):
        BatchSimulator("robust")
    with pytest.raises(ConfigError, match="threads"):
        BatchSimulator(loop, threads=0)
    with pytest.raises(ValueError, match="backend"):
        BatchSimulator(loop, backend="jit")


def test_fast_flags_agree_to_round_off(loop):
    sim = BatchSimulator(loop, threads=2, flags=FAST_FLAGS)
    scales = np.array([[0.5, 0.5], [8.0, 8.0]])
    res = sim.run(scales=scales)
    for i in range(2):
        m = compute_metrics(loop.run("compiled", scales=scales[i]))
        bad = {k: (res.metrics[k][i], m[k]) for k in METRIC_KEYS if not _same(res.metrics[k][i], m[k], k, False)}
        assert not bad, f"run {i}: {bad}"


@pytest.mark.parametrize("n,base", [(1, 10), (10, 10), (123, 10), (1000, 10), (37, 4)])
def test_nested_fold_is_the_fold_bit_for_bit(n, base):
    """Folds of folds apply the same step in the same order: equal to ``fold(n)`` to the last bit."""
    from casmm.loop.batch import nested_fold

    a = ca.SX.sym("a", 3)
    # a chaotic-ish map, so any change of order or rounding would show after a few steps
    F = ca.Function("f", [a], [ca.vertcat(ca.sin(3.1 * a[1]) + 0.9 * a[0], a[0] * a[2] - 0.3, a[1] / (1 + a[0] ** 2))])
    x0 = np.array([0.3, -0.2, 0.7])
    ref = np.asarray(F.fold(n)(x0)).ravel()
    got = np.asarray(nested_fold(F, n, base)(x0)).ravel()
    assert np.array_equal(got, ref)
    assert nested_fold(F, n, base).sz_w() <= F.fold(n).sz_w()


def test_compiled_driver_equals_the_vm_fold_bit_for_bit(loop, sim):
    """The compiled batch (run_parts driven from C, runs in threads) and the VM's nested fold of the
    same parts: the same operations in the same order, so every metric to the last bit."""
    p = RobotParams.paper()
    params = [p, RobotParams(**{**p.__dict__, "m_1": p.m_1 * 0.9})]
    scales = np.array([[0.5, 0.5], [8.0, 8.0]])
    a = sim.run(params_plant=params, scales=scales)
    b = BatchSimulator(loop, backend="vm").run(params_plant=params, scales=scales)
    assert all(np.array_equal(a.metrics[k], b.metrics[k], equal_nan=True) for k in METRIC_KEYS)
    assert np.array_equal(a.diverged_at, b.diverged_at, equal_nan=True)


def test_batch_library_serves_every_horizon(loop, sim):
    """A scenario of another length reuses the batch library (the horizon is a runtime input) and
    its metrics are the single runs' of that scenario."""
    import dataclasses

    from casmm.scenario import PaperTrajectory

    short = ClosedLoop(loop.controller, dataclasses.replace(loop.scenario, trajectory=PaperTrajectory(0.5, 1.0, 1.5)))
    other = BatchSimulator(short, threads=2)
    assert other.library.path == sim.library.path
    res = other.run(scales=[[1.0, 1.0], [3.0, 0.0]])
    for i, scale in enumerate(([1.0, 1.0], [3.0, 0.0])):
        m = compute_metrics(short.run("compiled", scales=scale))
        bad = {k: (res.metrics[k][i], m[k]) for k in METRIC_KEYS if not _same(res.metrics[k][i], m[k], k)}
        assert not bad, f"run {i}: {bad}"
