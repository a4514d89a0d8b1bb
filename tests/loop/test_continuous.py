"""The closed loop: constraint handling, force tracking, reproducibility, backends, errors.

Full 12 s runs take ~1 s each in the VM; they are shared through
module-scoped fixtures.
"""

import dataclasses

import numpy as np
import pytest

from casmm.control import ModelBasedController, RobustController
from casmm.scenario import Scenario
from casmm.errors import ConfigError, DivergenceError
from casmm.loop import ClosedLoop, SimOptions, rk4_stability_factor

#: The paper: "the maximum absolute error of force tracking is less than 0.017".
PAPER_FORCE_BOUND = 0.017


@pytest.fixture(scope="module")
def loops():
    return {(c.name, k): ClosedLoop(c, Scenario.paper(k)) for c in (RobustController(), ModelBasedController())
            for k in (1, 2)}


@pytest.fixture(scope="module")
def runs(loops):
    return {key: loop.run() for key, loop in loops.items()}


@pytest.mark.parametrize("cond", [1, 2])
def test_robust_force_tracking_meets_paper_bound(runs, cond):
    m = runs[("robust", cond)].metrics()
    assert m["max_force_err"] < PAPER_FORCE_BOUND
    # with the loop solved exactly, e_lambda = -zeta / (1 + K_lambda) (27): far below the bound
    assert m["max_force_err"] < 2e-3


@pytest.mark.parametrize("cond,bound", [(1, 0.1), (2, 3.0)])
def test_model_based_force_tracking_is_what_it_is(runs, cond, bound):
    """The comparison law does NOT meet the paper's 0.017 (measured 0.049 and 2.2 N): K_f = 1 only."""
    m = runs[("model-based", cond)].metrics()
    assert PAPER_FORCE_BOUND < m["max_force_err"] < bound


@pytest.mark.parametrize("key", [("robust", 1), ("robust", 2), ("model-based", 1), ("model-based", 2)])
def test_constraint_residuals(runs, key):
    res = runs[key]
    m = res.metrics()
    # onset projection + Baumgarte (beta = 20/s) hold the wall to round-off of the 1e-12 m kind
    assert m["max_theta_contact"] < 1e-9
    # q' = S nu by construction: A_v S = 0 up to round-off (paper: < 3e-16)
    assert m["max_nonholonomic"] < 1e-15
    assert m["contact_start"] == pytest.approx(3.0) and m["n_contact_switches"] == 2


@pytest.mark.parametrize("key,floor", [(("robust", 1), -1e-3), (("robust", 2), -1e-3),
                                       (("model-based", 1), -0.05), (("model-based", 2), -2.5)])
def test_sign_of_contact_force(runs, key, floor):
    """lambda_h >= 0 is a push. The robust law's bilateral (scheduled) contact force dips at most
    -2.6e-4 N at the onset where lambda_d ~ 0; the model-based law PULLS on the wall (measured
    -0.033 N and -1.9 N), which only a bilateral constraint can supply (see the unilateral runs)."""
    m = runs[key].metrics()
    assert m["min_lambda_contact"] > floor
    if key[0] == "model-based":
        assert m["min_lambda_contact"] < -1e-3


def test_tip_is_past_the_wall_at_T1_for_the_robust_controller(runs):
    """Tracking lag/overshoot leaves the tip 5.5 mm inside the wall at T1 (scheduled contact projects it)."""
    m = runs[("robust", 1)].metrics()
    assert 0.004 < m["onset_gap"] < 0.007
    assert m["max_penetration_free"] == pytest.approx(m["onset_gap"], rel=0.01)


def test_robust_vs_model_based_as_simulated(runs):
    """What casmm's simulation shows (docs/control.md): the robust law tracks force far better in both
    conditions and position better in condition 2, but uses more torque variation and energy."""
    for cond in (1, 2):
        r, mb = runs[("robust", cond)].metrics(), runs[("model-based", cond)].metrics()
        assert r["rmse_f"] < 0.1 * mb["rmse_f"]
        assert r["tec"] > mb["tec"] and r["tv_tau2"] > mb["tv_tau2"]
    r, mb = runs[("robust", 2)].metrics(), runs[("model-based", 2)].metrics()
    assert r["rmse_x"] < mb["rmse_x"] and r["rmse_y"] < mb["rmse_y"] and r["rmse_z"] < mb["rmse_z"]
    # condition 1: the computed-torque law is better along X^w only
    r, mb = runs[("robust", 1)].metrics(), runs[("model-based", 1)].metrics()
    assert mb["rmse_x"] < r["rmse_x"] and r["rmse_y"] < mb["rmse_y"] and r["rmse_z"] < mb["rmse_z"]


def test_robust_is_insensitive_to_the_disturbance_scale(runs):
    """Condition 2 has 16x the disturbance of condition 1; the robust law's RMSE_p moves < 10 %."""
    a, b = runs[("robust", 1)].metrics(), runs[("robust", 2)].metrics()
    for k in ("rmse_x", "rmse_y", "rmse_z"):
        assert abs(b[k] - a[k]) < 0.1 * a[k]


def test_reproducible_bit_for_bit(loops, runs):
    again = loops[("robust", 1)].run()
    for name in ("tau", "lambda_h", "X_T"):
        np.testing.assert_array_equal(getattr(again, name), getattr(runs[("robust", 1)], name))


@pytest.mark.codegen
def test_compiled_backend_equals_vm(loops, runs):
    from casmm.compiled import compiler_available

    if not compiler_available():
        pytest.skip("no C compiler: the compiled backend cannot be checked here")
    res = loops[("robust", 1)].run("compiled")
    ref = runs[("robust", 1)]
    for name in ("tau", "lambda_h", "X_T", "q"):
        a, b = getattr(res, name), getattr(ref, name)
        assert np.abs(a - b).max() <= 1e-9 * max(1.0, np.abs(b).max())
    # the same memory layout in both backends (C order, as the buffer writes it): NumPy's reductions
    # sum in memory order, so equal numbers in another layout could give metrics that differ in the last bit
    for name, b in ref.data.items():
        a = res.data[name]
        assert (a.flags.c_contiguous, a.flags.f_contiguous) == (b.flags.c_contiguous, b.flags.f_contiguous), name
    assert (res.x.flags.f_contiguous, res.x.flags.c_contiguous) == (ref.x.flags.f_contiguous, ref.x.flags.c_contiguous)
    assert res.x.flags.c_contiguous and res.data["tau"].flags.c_contiguous


def test_gains_are_runtime_inputs(loops):
    """A different gain set runs through the same Function (no rebuild) and changes the result."""
    from casmm.control.gains import Gains

    loop = loops[("robust", 1)]
    a = loop.run(gains=Gains(k=(30, 30, 300))).metrics()
    b = loop.run().metrics()
    assert a["rmse_x"] != b["rmse_x"]


def test_unilateral_contact_starts_when_the_tip_arrives():
    res = ClosedLoop(RobustController(), Scenario.paper(1), SimOptions(contact="unilateral")).run()
    m = res.metrics()
    assert 2.5 < m["contact_start"] < 3.0           # reaches the wall before T1 (overshoot)
    assert m["max_penetration_free"] < 1e-9           # no penetration while free: the wall is always there
    c = res.contact > 0.5
    assert res.lambda_h[c].min() >= -1e-9             # released before the wall would pull


def test_delayed_force_measurement_with_paper_gain_diverges_with_clear_error():
    """K_lambda = 12250 with a one-step-old force: lambda_k ~ -K_lambda lambda_{k-1}, violently unstable."""
    loop = ClosedLoop(RobustController(), Scenario.paper(1), SimOptions(force_measurement="delayed"))
    with pytest.raises(DivergenceError, match="simulation diverged") as info:
        loop.run()
    assert isinstance(info.value, FloatingPointError)  # what code written against the built-in catches


def test_joint_plant_condition2_needs_substeps_and_says_so():
    loop = ClosedLoop(RobustController(), Scenario.paper(2), SimOptions(plant="joint"))
    with pytest.raises(FloatingPointError, match=r"RK4 is unstable.*substeps=2"):
        loop.run()


def test_rk4_stability_factor():
    assert rk4_stability_factor(-2.785) == pytest.approx(1.0, abs=1e-3)
    assert rk4_stability_factor(-2.9) > 1.0 and rk4_stability_factor(-1.0) < 1.0


@pytest.mark.parametrize("kw,match", [({"plant": "rigid"}, "SimOptions.plant"),
                                      ({"contact": "soft"}, "SimOptions.contact"),
                                      ({"substeps": 0}, "SimOptions.substeps"),
                                      ({"baumgarte": -1.0}, "SimOptions.baumgarte")])
def test_bad_options(kw, match):
    with pytest.raises(ConfigError, match=match):
        SimOptions(**kw)


def test_bad_backend_and_inputs():
    loop = ClosedLoop(RobustController(), Scenario.nominal())
    with pytest.raises(ConfigError, match="backend: expected one of 'vm', 'compiled'"):
        loop.horizon_function("jit")
    with pytest.raises(ConfigError, match="scales"):
        loop.inputs(scales=(1.0,))
    with pytest.raises(ConfigError, match="controller: expected a casmm Controller"):
        ClosedLoop("robust", Scenario.nominal())


@pytest.mark.parametrize("make, field", [
    (lambda: SimOptions(contact="unilateral", release_tol=float("nan")), "SimOptions.release_tol"),
    (lambda: SimOptions(release_tol=-1.0), "SimOptions.release_tol"),
    (lambda: SimOptions(filter_tau=True), "SimOptions.filter_tau"),
    (lambda: SimOptions(baumgarte="fast"), "SimOptions.baumgarte"),
    (lambda: SimOptions(substeps=True), "SimOptions.substeps"),
])
def test_sim_options_name_the_bad_field(make, field):
    from casmm.errors import ConfigError

    with pytest.raises(ConfigError, match=field):
        make()


def test_run_arguments_are_checked_before_the_run():
    """A dict for gains or a string for parameters used to end in an AttributeError deep inside."""
    from casmm.errors import ConfigError

    loop = ClosedLoop(RobustController(), Scenario.paper(1))
    with pytest.raises(ConfigError, match="gains: expected a Gains record"):
        loop.inputs(gains={"k": 1})
    with pytest.raises(ConfigError, match="params_plant: expected a RobotParams"):
        loop.inputs(params_plant="abc")
    with pytest.raises(ConfigError, match="scales"):
        loop.inputs(scales=[1.0])


@pytest.mark.codegen
def test_exact_flags_library_is_bit_identical_to_O1(loops, tmp_path):
    """ClosedLoop's compiled runs (the step library driven from C, EXACT_FLAGS: -O3 -march=native, no
    contraction, no NULL tests of input loads so sin/cos pair into sincos) give the same numbers as
    casmm 0.4's form, the whole horizon as one mapaccum with the reference computed inside, built
    at -O1: to the last bit, every output, every step."""
    from casmm.compiled import EXACT_FLAGS, compile_function, compiler_available
    from casmm.loop.continuous import _BufferedCall

    if not compiler_available():
        pytest.skip("no C compiler: the compiled backend cannot be checked here")
    loop = loops[("robust", 1)]
    assert loop.runner.flags == EXACT_FLAGS and "-ffp-contract=off" in EXACT_FLAGS
    o1 = _BufferedCall(compile_function(loop.horizon_broadcast, flags=("-O1",), cache_dir=tmp_path),
                       loop.scenario.n_steps, loop.scenario.dt)
    inp = loop.inputs(scales=(8.0, 8.0))
    args = (inp["x0"], inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])
    (xa, ya), (xb, yb) = loop.runner(*args), o1(*args)
    assert np.array_equal(xa, xb) and all(np.array_equal(a, b, equal_nan=True) for a, b in zip(ya, yb))


@pytest.mark.codegen
def test_horizon_length_is_a_runtime_input(loops):
    """One step library serves every horizon: a shorter run is the first rows of the long one, and
    a scenario of another length (and trajectory timing) loads the same library, compiling nothing."""
    from casmm.compiled import compiler_available
    from casmm.scenario import PaperTrajectory

    if not compiler_available():
        pytest.skip("no C compiler: the compiled backend cannot be checked here")
    loop = loops[("robust", 2)]
    inp = loop.inputs()
    args = (inp["x0"], inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])
    X, Y = loop.runner(*args)
    Xs, Ys = loop.runner(*args, n_steps=1234)
    assert np.array_equal(Xs, X[:1234]) and all(np.array_equal(a, b[:1234]) for a, b in zip(Ys, Y))
    short = dataclasses.replace(loop.scenario, trajectory=PaperTrajectory(1.0, 2.0, 3.0))
    other = ClosedLoop(loop.controller, short, loop.options)
    assert other.scenario.n_steps == 3000
    assert other.runner.library == loop.runner.library  # the same file: nothing compiled for it
    res = other.run("compiled")
    assert np.array_equal(res.x, other.run("vm").x)


def test_reference_table_rows_are_the_reference_at_their_times(loops):
    """The tabulated reference (what the compiled step reads) is the lazy reference and the
    disturbance signals at each stage time, bit for bit with the VM's evaluation of the same Function."""
    from casmm.compiled import compiler_available
    from casmm.scenario import lazy_trajectory_function
    from casmm.scenario.disturbances import disturbance_signals

    loop = loops[("model-based", 1)]
    n = 500
    if compiler_available():
        t, R = loop.reference_table(n)
        vm = np.asarray(loop.reference.map(n)(t[None, :])).T
        assert np.array_equal(R, vm)
        assert not R.flags.writeable  # shared by every run and thread of the loop
    lazy = lazy_trajectory_function(loop.scenario.trajectory, loop.scenario.surface)
    t_k = 2.5  # the row's first block: every desired signal and sin(w t) at t_k
    row = np.asarray(loop.reference(t_k)).ravel()
    head = np.concatenate([np.asarray(v).ravel() for v in lazy(t_k)] + [np.asarray(disturbance_signals(t_k)).ravel()])
    assert np.array_equal(row[:head.size], head)
    assert row.size == loop.n_ref > head.size  # then the stage rows at t_k + h/2 and t_k + h


@pytest.mark.codegen
def test_compiled_horizon_function_equals_vm(loops):
    """horizon_function('compiled') maps the compiled step and reference in CasADi: the VM's numbers."""
    from casmm.compiled import compiler_available

    if not compiler_available():
        pytest.skip("no C compiler: the compiled backend cannot be checked here")
    loop = loops[("robust", 1)]
    inp = loop.inputs()
    args = (inp["x0"], inp["t"], inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])
    a, b = loop.horizon_function("compiled")(*args), loop.horizon(*args)
    assert all(np.array_equal(np.asarray(u), np.asarray(v), equal_nan=True) for u, v in zip(a, b))
