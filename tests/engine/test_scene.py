"""The rolling MuJoCo scene: it loads, rests, rolls, and its inertia is casmm's where it should be.

Nothing here imposes the nonholonomic constraint: the wheels roll on the floor by friction
and the tests measure how closely (39) and casmm's M_j, C_j hold. Every tolerance is either
round-off (the projected inertia, exact configurations) or a bound derived from the contact
model and stated next to it (docs/engine.md has the measured numbers). About 3.2 s of
simulated time in total.
"""

import numpy as np
import pytest

from casmm import InitialState, MobileManipulator, RobotParams
from casmm.engine import (MASS_MODELS, NAMES, TIP_RADIUS, contact_damping, joint_space_bias, joint_space_inertia,
                          mass_model_difference, nonholonomic_slip, platform_masses, platform_tilt, rolling_scene_mjcf,
                          set_state, state_from_engine, tip_sensor_force, velocity_map, wall_contact)
from tests.helpers import random_states

mujoco = pytest.importorskip("mujoco", reason="the engine scene needs `pip install mujoco` (test extra)")
casadi = pytest.importorskip("casadi")

pytestmark = pytest.mark.engine

PAPER = RobotParams.paper()
# Unequal, physically valid inertias (triangle inequality holds for the compensated chassis)
# and a different geometry, so a swapped axis or a wrong offset cannot hide.
ASYMMETRIC = PAPER.replace(I_1_xx=0.05, I_1_yy=0.045, I_1_zz=0.01, I_2_xx=0.009, I_2_yy=0.008,
                           I_2_zz=0.002, I_p_xx=0.06, I_p_yy=0.09, d=0.13, z_arm=0.2, m_sensor=0.2)
PARAM_SETS = {"paper": PAPER, "asymmetric": ASYMMETRIC}
ROUNDOFF = 1e-12


def _load(params=PAPER, **kw):
    m = mujoco.MjModel.from_xml_string(rolling_scene_mjcf(params, **kw))
    return m, mujoco.MjData(m)


def _rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300)


def _tip_world(mm, q):
    X = mm.ee_position(q)                       # casmm's X_T = (y_e, z_e, x_e)
    return np.array([X[2], X[0], X[1]])


def _arm_gravity(mm, q):
    """casmm's joint-space gravity torques of the arm at q (to hold it still open-loop)."""
    return (mm.gravity(q) @ mm.S(q))[2:]


def _casmm_stepper(params, h, extra_coriolis=None, feedback=None):
    """RK4 step of casmm's joint-space model (6), q' = S nu,
    M_j nu' = u + feedback(q, nu) - C_j nu - N_j - extra_coriolis(nu)."""
    ca = casadi
    mm = MobileManipulator(params)
    f, p = mm.fn, params.vector()
    x, u = ca.SX.sym("x", 9), ca.SX.sym("u", 4)
    q, nu = x[:5], x[5:]
    extra = ca.SX.zeros(4) if extra_coriolis is None else extra_coriolis(nu)
    tau = u if feedback is None else u + feedback(q, nu)
    xd = ca.vertcat(f.S(q, p) @ nu, ca.solve(f.M_j(q, p), tau - f.C_j(q, nu, p) @ nu - f.N_j(q, nu, p) - extra))
    rhs = ca.Function("rhs", [x, u], [xd])
    k1 = rhs(x, u)
    k2 = rhs(x + h / 2 * k1, u)
    k3 = rhs(x + h / 2 * k2, u)
    k4 = rhs(x + h * k3, u)
    return ca.Function("step", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


#: Onset window after a torque step (s): the friction rows relax at b ≈ 526 1/s, so 20 ms
#: is > 10 time constants.
ONSET = 0.02


def _check_lateral_slip_model(model, slips, dt):
    """Lateral slip of the axle midpoint against MuJoCo's velocity-stabilization lag −v ω / b.

    After the onset window the slip is −v ω / b to 10 % of its largest value + 2e-5 m/s
    (the friction rows' residual softness, impratio 10). Inside the window a torque step
    demands a lateral force step (the COM is ahead of the axle, so a yaw acceleration needs
    m a ω̇ sideways), which the rows also take ~1/b to supply: |slip| < 2e-4 m/s there.
    Returns the largest |slip|.
    """
    pair = model.pair(f"{NAMES.wheel_geoms[0]}_floor")
    b = contact_damping(pair.solref[0], pair.solimp[1])
    lat = np.array([s["lateral"] for s in slips])
    pred = np.array([-s["v"] * s["omega"] / b for s in slips])
    k = int(round(ONSET / dt))
    assert np.abs(lat[:k]).max() < 2e-4
    assert np.abs(lat[k:] - pred[k:]).max() <= 0.1 * np.abs(pred).max() + 2e-5
    return np.abs(lat).max()


def _first_moment_coriolis(params):
    """mass_model_difference's C_j nu term as a CasADi expression of nu (compensated scene)."""
    ca = casadi
    r, l = params.r_w, params.l
    dma = mass_model_difference(params, "compensated")["delta_first_moment"]

    def extra(nu):
        v = r * (nu[0] + nu[1]) / 2
        w = r * (nu[1] - nu[0]) / (2 * l)
        fv, fw = -dma * w * w, dma * v * w
        return ca.vertcat(r / 2 * fv - r / (2 * l) * fw, r / 2 * fv + r / (2 * l) * fw, 0, 0)
    return extra


# --------------------------------------------------------------------------- loading

def test_scene_compiles_and_loads():
    m, d = _load()
    assert (m.nq, m.nv, m.nu) == (7 + 4, 6 + 4, 4)
    assert [m.actuator(i).name for i in range(m.nu)] == list(NAMES.actuators)
    P = PAPER
    assert m.body(NAMES.platform).subtreemass[0] == pytest.approx(P.m_p + P.m_1 + P.m_2 + P.m_sensor, rel=1e-14)
    assert m.body(NAMES.platform).mass[0] == pytest.approx(P.m_p - 2 * P.m_w, rel=1e-14)
    assert m.body(NAMES.wheel_geoms[0]).mass[0] == pytest.approx(P.m_w, rel=1e-14)
    assert m.opt.gravity[2] == -P.g
    # the wall's face is the plane x = surface_x
    g = m.geom(NAMES.wall_geom)
    assert g.pos[0] - g.size[0] == pytest.approx(2.0, abs=1e-15)
    m2, _ = _load(surface_x=None)
    with pytest.raises(KeyError):
        m2.geom(NAMES.wall_geom)
    mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))


def test_mass_models_keep_the_platform_mass():
    for mode in MASS_MODELS:
        m, _ = _load(mass_model=mode)
        ms = platform_masses(PAPER, mode)
        assert m.body(NAMES.platform).mass[0] + 2 * m.body(NAMES.wheel_geoms[0]).mass[0] == pytest.approx(PAPER.m_p)
        assert m.body(NAMES.platform).inertia[2] == pytest.approx(ms["chassis_I_zz"], rel=1e-12)
    assert platform_masses(PAPER, "compensated")["chassis_I_zz"] == pytest.approx(0.1 - 2 * 1.5 * (0.17**2 - 0.1**2))


@pytest.mark.parametrize("kw, match", [
    ({"mass_model": "heavy"}, "mass_model"),
    ({"cone": "round"}, "cone"),
    ({"integrator": "leapfrog"}, "integrator"),
    ({"floor_friction": 0.0}, "floor_friction"),
    ({"timestep": -1e-3}, "timestep"),
    ({"solref": (0.01,)}, "solref"),
    ({"caster_x": -0.1}, "caster_x"),
    ({"surface_x": float("nan")}, "surface_x"),
])
def test_bad_arguments_are_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        rolling_scene_mjcf(PAPER, **kw)


def test_inconsistent_inertia_is_rejected_with_a_reason():
    with pytest.raises(ValueError, match="triangle inequality"):
        rolling_scene_mjcf(PAPER.replace(I_p_xx=0.2, I_p_yy=0.3))
    with pytest.raises(ValueError, match="lumped"):
        rolling_scene_mjcf(PAPER.replace(m_w=6.0))


def test_checks_refuse_a_model_that_is_not_the_rolling_scene():
    from casmm.engine.mjcf import planar_mjcf
    m = mujoco.MjModel.from_xml_string(planar_mjcf(PAPER))
    with pytest.raises(ValueError, match="rolling scene"):
        state_from_engine(m, mujoco.MjData(m))


# --------------------------------------------------------------------------- conventions

def test_free_joint_velocity_convention():
    """qvel of the free joint = [world linear velocity of the body origin, BODY-frame angular
    velocity] (google-deepmind/mujoco #691): integrate a tilted pose and compare."""
    m, d = _load()
    quat = np.array([0.9, 0.2, -0.3, 0.25])
    quat /= np.linalg.norm(quat)
    d.qpos[3:7] = quat
    qvel = np.zeros(m.nv)
    qvel[0:3] = [0.3, -0.2, 0.1]
    qvel[3:6] = [0.4, -0.7, 1.1]
    h = 1e-6
    qpos = d.qpos.copy()
    mujoco.mj_integratePos(m, qpos, qvel, h)
    R0, R1 = np.zeros(9), np.zeros(9)
    mujoco.mju_quat2Mat(R0, quat)
    mujoco.mju_quat2Mat(R1, qpos[3:7])
    R0, R1 = R0.reshape(3, 3), R1.reshape(3, 3)
    W = (R0.T @ (R1 - R0) / h)                  # body-frame skew matrix of omega
    assert np.allclose([W[2, 1], W[0, 2], W[1, 0]], qvel[3:6], atol=1e-5)
    assert np.allclose((qpos[0:3] - d.qpos[0:3]) / h, qvel[0:3], atol=1e-9)


def test_state_roundtrip_and_wheel_sign(rng):
    m, d = _load()
    mm = MobileManipulator(PAPER)
    for q, nu in random_states(rng, 10):
        set_state(m, d, PAPER, q, nu, phi=[0.3, -1.2])
        q2, nu2, phi2 = state_from_engine(m, d)
        dth = np.angle(np.exp(1j * (q2[2] - q[2])))
        assert np.allclose(q2[[0, 1, 3, 4]], q[[0, 1, 3, 4]], atol=1e-14) and abs(dth) < 1e-14
        assert np.allclose(nu2, nu, atol=1e-14) and np.allclose(phi2, [0.3, -1.2], atol=1e-14)
        # the engine's COG velocity and yaw rate are casmm's S nu
        qd = mm.S(q) @ nu
        assert np.allclose(d.qvel[0:2], qd[0:2], atol=1e-13)
        assert d.qvel[5] == pytest.approx(qd[2], abs=1e-13)        # level: body z = world z
        slip = nonholonomic_slip(m, d, PAPER)
        assert max(abs(slip["lateral"]), abs(slip["longitudinal"]), abs(slip["yaw"])) < 1e-13
    # positive wheel rates roll forward (casmm's S_v sign)
    q = np.array([0.0, 0.0, 0.7, 0.0, 0.0])
    set_state(m, d, PAPER, q, [1.0, 1.0, 0.0, 0.0])
    heading = np.array([np.cos(0.7), np.sin(0.7)])
    assert d.qvel[0:2] @ heading == pytest.approx(PAPER.r_w, rel=1e-14)


def test_tip_site_is_casmm_forward_kinematics_at_exact_states(rng):
    """With the engine placed exactly at q (level, COG at z_cog) the tip site is eq. (40)."""
    for params in PARAM_SETS.values():
        m, d = _load(params)
        mm = MobileManipulator(params)
        for q, _ in random_states(rng, 10):
            set_state(m, d, params, q)
            assert np.abs(d.site(NAMES.tip_site).xpos - _tip_world(mm, q)).max() < ROUNDOFF


# --------------------------------------------------------------------------- rest

def test_robot_rests_level_on_wheels_and_caster():
    """Zero torques, arm hanging straight down (an equilibrium): after 1 s the COG height is
    steady and the platform level.

    Bounds: MuJoCo's soft contacts settle at a penetration of order
    (1 − d) g / (d k) with k = 1/(d_max² t_c²): ≈ 1e-5 m for t_c = 4 ms (it differs between
    the wheel and caster contacts through their inverse-inertia weights). The tilt is the
    penetration difference over the 0.30 m wheelbase / 0.34 m track, ~1e-4 rad at most;
    we assert sink < 5e-5 m and roll, pitch < 2e-4 rad. Steady: the COG height varies by
    < 1e-9 m over the last 0.5 s.
    """
    m, d = _load()
    q = InitialState.paper().q0.copy()
    q[4] = -np.pi / 2
    set_state(m, d, PAPER, q)
    z, tilt = [], []
    for _ in range(1000):
        mujoco.mj_step(m, d)
        t = platform_tilt(m, d)
        z.append(t["z"])
        tilt.append((t["roll"], t["pitch"]))
    z, tilt = np.array(z), np.array(tilt)
    assert 0 < PAPER.z_cog - z[-1] < 5e-5
    assert np.ptp(z[500:]) < 1e-9
    assert np.abs(tilt).max() < 2e-4
    assert {m.geom(c.geom2).name for c in d.contact[:d.ncon]} == {*NAMES.wheel_geoms, NAMES.caster_geom}
    q_e, nu_e, _ = state_from_engine(m, d)
    assert np.abs(q_e[:3] - q[:3]).max() < 1e-5 and np.abs(nu_e).max() < 1e-4

    # the tip site follows casmm's forward kinematics of the engine's q up to what the floor
    # compliance moves: the sink (the arm base is rigidly on the COG) plus tilt times the
    # distance from the COG to the tip
    mm = MobileManipulator(PAPER)
    t = platform_tilt(m, d)
    tip = d.site(NAMES.tip_site).xpos
    lever = np.linalg.norm(tip - d.body(NAMES.platform).xpos)
    bound = (PAPER.z_cog - t["z"]) + t["tilt"] * lever + 1e-9
    assert np.linalg.norm(tip - _tip_world(mm, q_e)) <= bound
    assert bound < 1e-4


# --------------------------------------------------------------------------- rolling

@pytest.fixture(scope="module")
def drive_run():
    """Table 5 pose, arm held by casmm's gravity torques for 0.1 s of settling, then 1 s of
    equal wheel torques 1 N m with the arm torques kept constant (open loop)."""
    m, d = _load(surface_x=None)
    mm = MobileManipulator(PAPER)
    q0 = InitialState.paper().q0
    u = np.r_[0.0, 0.0, _arm_gravity(mm, q0)]
    set_state(m, d, PAPER, q0)
    for _ in range(100):
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
    start = state_from_engine(m, d)
    u[:2] = 1.0
    log = {"q": [], "slip": [], "tilt": [], "Mj_rel": []}
    for i in range(1000):
        d.ctrl[:] = u
        mujoco.mj_step(m, d)
        q, nu, _ = state_from_engine(m, d)
        log["q"].append(q)
        log["slip"].append(nonholonomic_slip(m, d, PAPER))
        if i % 100 == 99:
            log["tilt"].append(platform_tilt(m, d)["tilt"])
            log["Mj_rel"].append(_rel(joint_space_inertia(m, d, PAPER), mm.joint_space(q, nu)["M_j"]))
    return {"model": m, "start": start, "u": u, "q": np.array(log["q"]), "slip": log["slip"],
            "tilt": np.array(log["tilt"]), "Mj_rel": np.array(log["Mj_rel"])}


def test_equal_torques_drive_forward_with_small_slip(drive_run):
    """Equal torques move the platform forward; the lateral slip of the axle midpoint is the
    velocity-stabilization lag of MuJoCo's friction rows, ``−v ω / b`` (scene docstring).

    The arm points sideways (Table 5), so the yaw coupling in M_j turns the robot slightly
    (casmm predicts the same, test_open_loop_response_matches_casmm). Bounds: the slip follows
    ``−v ω / b`` (:func:`_check_lateral_slip_model`), ~0.25 mm/s at v = 1.34 m/s,
    ω = 0.09 rad/s; the
    longitudinal residual comes from the sunk sphere's rolling radius (r_w − δ/2, δ ≈ 1.4e-5 m,
    so δ/2 · φ̇ ≈ 1e-4 m/s at 12 rad/s) plus the traction creep at torque onset: < 1e-3 m/s;
    the yaw-rate residual is the same effect on ω: < 1e-4 rad/s.
    """
    m, q = drive_run["model"], drive_run["q"]
    q_start = drive_run["start"][0]
    heading = np.array([np.cos(q_start[2]), np.sin(q_start[2])])
    moved = q[-1, :2] - q_start[:2]
    assert moved @ heading > 0.5                               # ~0.67 m in 1 s
    assert abs(q[-1, 2] - q_start[2]) < 0.15                   # mostly straight
    max_slip = _check_lateral_slip_model(m, drive_run["slip"], 1e-3)
    assert 0 < max_slip < 5e-4                                 # not imposed, but small
    assert max(abs(s["longitudinal"]) for s in drive_run["slip"]) < 1e-3
    assert max(abs(s["yaw"]) for s in drive_run["slip"]) < 1e-4


def test_opposite_torques_spin_in_place():
    """Opposite torques with the arm held on the body axis (a mirror-symmetric robot; a stiff
    PD plus casmm's gravity torque keeps it there, otherwise it lags the turning platform).

    The platform turns about the axle midpoint; it is not perfectly "in place" in casmm either:
    the forward equation ``m v̇ − m a ω² = (τ_L + τ_R)/r_w`` makes a spinning robot whose COM
    is ahead of the axle creep forward. So the check is against casmm's model (6) run with the
    same torques and arm PD (plus the compensated scene's first-moment term): the axle midpoint
    agrees to < 1 mm while moving ~7 mm, the heading to < 5 mrad (O(Δt) integration error
    while turning ~0.5 rad, docs/engine.md), and the lateral slip follows −v ω / b
    (:func:`_check_lateral_slip_model`): < 3e-4 m/s, the onset transient and the forward
    creep (v reaches 0.04 m/s) times ω / b."""
    m, d = _load(surface_x=None)
    mm = MobileManipulator(PAPER)
    q0 = np.array([0.4, -1.8, -0.87, 0.0, -0.353])
    g = _arm_gravity(mm, q0)
    kp, kd = 400.0, 20.0

    def arm(q, nu):
        return g - kp * (q[3:] - q0[3:]) - kd * nu[2:]
    set_state(m, d, PAPER, q0)
    for _ in range(50):
        q, nu, _ = state_from_engine(m, d)
        d.ctrl[:] = [0, 0, *arm(q, nu)]
        mujoco.mj_step(m, d)
    q_start, nu_start, _ = state_from_engine(m, d)
    slips = []
    for _ in range(500):
        q, nu, _ = state_from_engine(m, d)
        d.ctrl[:] = [-0.5, 0.5, *arm(q, nu)]
        mujoco.mj_step(m, d)
        slips.append(nonholonomic_slip(m, d, PAPER))
    q = state_from_engine(m, d)[0]

    def feedback(qs, nus):
        return casadi.vertcat(0, 0, -kp * (qs[3] - q0[3]) - kd * nus[2], -kp * (qs[4] - q0[4]) - kd * nus[3])
    step = _casmm_stepper(PAPER, 1e-3, _first_moment_coriolis(PAPER), feedback)
    x = casadi.DM(np.r_[q_start, nu_start])
    for _ in range(500):
        x = step(x, np.r_[-0.5, 0.5, g])
    q_c = np.array(x).ravel()[:5]

    def axle(q):
        return q[:2] - PAPER.d * np.array([np.cos(q[2]), np.sin(q[2])])
    assert q[2] - q_start[2] > 0.3                             # turned left (R forward)
    assert np.linalg.norm(axle(q) - axle(q_start)) < 2e-2      # nearly in place ...
    assert np.linalg.norm(axle(q) - axle(q_c)) < 1e-3          # ... exactly as casmm predicts
    assert abs(q[2] - q_c[2]) < 5e-3
    assert _check_lateral_slip_model(m, slips, 1e-3) < 3e-4


# --------------------------------------------------------------------------- inertia

@pytest.mark.parametrize("mode", MASS_MODELS)
@pytest.mark.parametrize("name", PARAM_SETS)
def test_projected_inertia_and_bias_match_casmm_up_to_the_mass_model(name, mode, rng):
    """S_engᵀ M S_eng and S_engᵀ (M Ṡ nu + bias − passive) of the free-floating engine model,
    at exact (level) states, equal casmm's M_j and C_j nu + N_j plus the predicted difference
    of the mass model (zero for "lumped"; zero in M_j for "compensated") to round-off."""
    params = PARAM_SETS[name]
    m, d = _load(params, mass_model=mode)
    mm = MobileManipulator(params)
    for q, nu in random_states(rng, 10):
        set_state(m, d, params, q, nu)
        js = mm.joint_space(q, nu)
        diff = mass_model_difference(params, mode, nu)
        assert _rel(joint_space_inertia(m, d, params), js["M_j"] + diff["M_j"]) < ROUNDOFF
        assert _rel(joint_space_bias(m, d, params), js["C_j"] @ nu + js["N_j"] + diff["C_j_nu"]) < ROUNDOFF
    if mode in ("compensated", "lumped"):
        assert np.abs(mass_model_difference(params, mode)["M_j"]).max() == 0.0


def test_mass_model_difference_numbers():
    """The explained differences for Table 4: ΔI_A = 2 m_w (l² − d²), Δ(m a) = −2 m_w d."""
    raw = mass_model_difference(PAPER, "raw", [1.0, 2.0, 0, 0])
    assert raw["delta_I_A"] == pytest.approx(0.0567, rel=1e-12)
    assert raw["delta_first_moment"] == pytest.approx(-0.3, rel=1e-12)
    b = PAPER.r_w / (2 * PAPER.l)
    assert raw["M_j"][0, 0] == pytest.approx(0.0567 * b * b, rel=1e-12)
    assert raw["M_j"][0, 1] == pytest.approx(-0.0567 * b * b, rel=1e-12)
    assert mass_model_difference(PAPER, "lumped", [1.0, 2.0, 0, 0])["C_j_nu"].tolist() == [0, 0, 0, 0]


def test_projected_inertia_along_the_drive(drive_run):
    """Along the simulated run (actual engine poses, slightly tilted and sunk) the compensated
    scene's M_j stays casmm's: M depends on the orientation to first order in the tilt, with
    O(1) lever arms, so the relative difference is bounded by 2 × tilt (tilt ≤ 1e-4 rad)."""
    assert drive_run["tilt"].max() < 1e-4
    assert np.all(drive_run["Mj_rel"] <= 2 * drive_run["tilt"] + ROUNDOFF)


def test_velocity_map_is_rolling_without_slip():
    m, d = _load()
    q = np.array([0.2, -0.4, 1.1, 0.3, 0.2])
    set_state(m, d, PAPER, q)
    S = velocity_map(m, d, PAPER)
    assert S.shape == (m.nv, 4)
    mm = MobileManipulator(PAPER)
    assert np.allclose(S[[0, 1, 5]][:, :2], mm.S(q)[:3, :2], atol=1e-15)
    assert np.all(S[[2, 3, 4]] == 0)


# --------------------------------------------------------------------------- dynamics

def test_open_loop_response_matches_casmm(drive_run):
    """The engine's open-loop response to the drive torques against casmm's model (6) from the
    same start, integrated with RK4: once the first-moment Coriolis term of the compensated
    scene is added to casmm, the two agree to the engine's O(Δt) integration and slip error
    (measured 0.5 mm and 0.2 mrad after 1 s; it shrinks ~4x at Δt = 0.25 ms, docs/engine.md).
    Without the term, the heading differs by several mrad, the size of that term's effect."""
    q_e = drive_run["q"]
    q_s, nu_s, _ = drive_run["start"]
    u = drive_run["u"]

    def run(extra):
        step = _casmm_stepper(PAPER, 1e-3, extra)
        x = casadi.DM(np.r_[q_s, nu_s])
        out = []
        for _ in range(len(q_e)):
            x = step(x, u)
            out.append(np.array(x).ravel()[:5])
        return np.array(out)

    explained = np.abs(run(_first_moment_coriolis(PAPER)) - q_e).max(axis=0)
    assert explained[:2].max() < 2e-3 and explained[2:].max() < 1e-3
    plain = np.abs(run(None) - q_e).max(axis=0)
    assert plain[2] > 3 * explained[2]


# --------------------------------------------------------------------------- wall

def test_wall_pushes_the_tip_towards_minus_x():
    """Facing the wall with the tip 0.1 mm inside it, small forward wheel torques keep it pressed:
    the contact force on the tip is along −x, so casmm's λ_h = −F_x ≥ 0, about the
    2 τ / r_w the wheels push with; the F/T sensor reads λ_h in x (up to 7.5 g × the
    tip acceleration) and the sensor mass's weight in z."""
    mm = MobileManipulator(PAPER)
    q = np.array([0.0, 0.0, 0.0, 0.0, -0.353])
    x_e = _tip_world(mm, q)[0]
    m, d = _load(surface_x=x_e + TIP_RADIUS - 1e-4)
    set_state(m, d, PAPER, q)
    first = wall_contact(m, d)
    assert first["n_contacts"] == 1 and first["penetration"] == pytest.approx(1e-4, abs=1e-9)
    assert first["lambda_h"] > 0 and first["force"][0] < 0
    g = _arm_gravity(mm, q)
    tau = 0.05
    for _ in range(500):
        qq, nu, _ = state_from_engine(m, d)
        d.ctrl[:] = [tau, tau, *(g - 100 * (qq[3:] - q[3:]) - 5 * nu[2:])]
        mujoco.mj_step(m, d)
    c = wall_contact(m, d)
    assert c["lambda_h"] == pytest.approx(2 * tau / PAPER.r_w, rel=0.25)
    assert np.allclose(c["force"][1:], 0, atol=1e-9) and c["penetration"] < 1e-4
    f = tip_sensor_force(m, d)
    assert f[0] == pytest.approx(c["lambda_h"], abs=1e-3)
    assert f[2] == pytest.approx(PAPER.m_sensor * PAPER.g, abs=1e-3)
    # no wall, no contact force
    m2, d2 = _load(surface_x=None)
    set_state(m2, d2, PAPER, q)
    assert wall_contact(m2, d2)["lambda_h"] == 0.0
