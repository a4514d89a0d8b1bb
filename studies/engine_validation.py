"""Engine validation: the paper's Gazebo study (Section 5, Figures 8-11) redone in MuJoCo.

    python studies/engine_validation.py --out results

writes ``results/engine_validation.md`` (the table and the explanation of every large
difference), ``results/engine_validation.json`` (the rows), ``results/engine_fig8_joint_velocities.png``,
``engine_fig9_platform.png``, ``engine_fig10_tip.png``, ``engine_force.png``,
``engine_fig11_torques.png`` and ``results/benchmarks_engine.md`` (real-time factors).

Every row runs the paper's condition 1 (12 s) with one controller Function
(:func:`casmm.control.function.controller_function`, the same law ClosedLoop integrates); the
numbers of each run are :func:`casmm.engine.validation.validation_metrics`. Runs are cached in
``casmm.store.cache_dir("engine-validation")`` (:class:`casmm.store.ArrayCache`) by a digest of the row's
settings and of the source of the modules that produce it, so an interrupted study resumes:
finished rows are loaded, the table is rewritten after every row. ``--fresh`` ignores the cache.
"""

from __future__ import annotations

import argparse
import sys
import io
import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from casmm.control import make_controller
from casmm.control.gains import Gains, NullSpaceGains, load_gains
from casmm.control.null_space import with_null_space
from casmm.engine.loop import EngineLoop, EngineOptions, EngineResult
from casmm.engine.validation import heading_deviation, platform_velocity, torque_residuals, validation_metrics
from casmm.errors import EngineDiverged
from casmm.loop import ClosedLoop, SimOptions, SimResult
from casmm.scenario import Scenario
from casmm.store import (ArrayCache, Progress, atomic_write_bytes, atomic_write_text, cache_dir, digest,
                         source_digest)

ROOT = Path(__file__).resolve().parents[1]
CACHE = cache_dir("engine-validation")
CONDITION = 1
#: the force gain a one-step-delayed force sample tolerates (docs/engine.md): pole -d K_lambda
K_LAMBDA_SAMPLED = 0.5
#: What produces a row's arrays (the cache key's source digest).
SOURCES = ("casmm/engine", "casmm/control", "casmm/loop", "casmm/scenario", "casmm/model", "casmm/params.py")


@dataclass(frozen=True)
class Row:
    key: str
    label: str
    gains: str                    # "paper", "sampled" (Table 5 with K_lambda = 0.5), "tuned"
    sim: str                      # "casadi" or "engine"
    plant: str = "task"           # casadi rows
    engine: dict = field(default_factory=dict)   # EngineOptions fields; "cascade" -> CascadeSettings fields
    null_space: str = "off"       # the null-space term (casmm.control.null_space), NullSpaceGains() defaults


#: The null-space rows (issue 12): the term in CasADi's joint plant and in both engine modes; their
#: table compares each with its term-free row (:data:`NULL_SPACE_REFERENCE`).
NULL_SPACE_ROWS = [
    Row("ns-casadi-joint", "CasADi, joint plant (6), null-space damp", "paper", "casadi", plant="joint",
        null_space="damp"),
    Row("ns-torque", "MuJoCo torque, 1 kHz, algebraic force, null-space damp", "paper", "engine", null_space="damp"),
    Row("ns-cascade", "MuJoCo cascade, algebraic force, null-space damp", "paper", "engine",
        engine={"mode": "cascade"}, null_space="damp"),
    Row("ns-torque-heading", "MuJoCo torque, 1 kHz, algebraic force, null-space heading", "paper", "engine",
        null_space="heading"),
    Row("ns-cascade-heading", "MuJoCo cascade, algebraic force, null-space heading", "paper", "engine",
        engine={"mode": "cascade"}, null_space="heading"),
]
#: Each null-space row's term-free counterpart.
NULL_SPACE_REFERENCE = {"ns-casadi-joint": "casadi-joint", "ns-torque": "torque", "ns-cascade": "cascade",
                        "ns-torque-heading": "torque", "ns-cascade-heading": "cascade"}


def _rows(tuned: bool) -> list[Row]:
    rows = [
        Row("casadi-task", "CasADi, task plant (14) — `casmm simulate`", "paper", "casadi"),
        Row("casadi-joint", "CasADi, joint plant (6)", "paper", "casadi", plant="joint"),
        Row("torque", "MuJoCo torque, 1 kHz, algebraic force (default)", "paper", "engine"),
        Row("torque-2k", "MuJoCo torque, 2 kHz, algebraic force", "paper", "engine", engine={"control_substeps": 2}),
        Row("torque-delayed", "MuJoCo torque, 1 kHz, delayed force", "paper", "engine",
            engine={"force_measurement": "delayed"}),
        Row("cascade", "MuJoCo cascade, algebraic force (default)", "paper", "engine", engine={"mode": "cascade"}),
        Row("cascade-half", "MuJoCo cascade, algebraic, linear command halved (paper)", "paper", "engine",
            engine={"mode": "cascade", "cascade": {"linear_command_scale": 0.5}}),
        Row("cascade-delayed", "MuJoCo cascade, delayed force", "paper", "engine",
            engine={"mode": "cascade", "force_measurement": "delayed"}),
        Row("s-casadi-task", "CasADi, task plant", "sampled", "casadi"),
        Row("s-torque-delayed", "MuJoCo torque, 1 kHz, delayed force", "sampled", "engine",
            engine={"force_measurement": "delayed"}),
        Row("s-cascade-delayed", "MuJoCo cascade, delayed force", "sampled", "engine",
            engine={"mode": "cascade", "force_measurement": "delayed"}),
    ]
    if tuned:
        rows += [Row("t-casadi-task", "CasADi, task plant", "tuned", "casadi"),
                 Row("t-torque", "MuJoCo torque, 1 kHz, algebraic force", "tuned", "engine"),
                 Row("t-torque-delayed", "MuJoCo torque, 1 kHz, delayed force", "tuned", "engine",
                     engine={"force_measurement": "delayed"}),
                 Row("t-cascade", "MuJoCo cascade, algebraic force", "tuned", "engine", engine={"mode": "cascade"})]
    return rows + NULL_SPACE_ROWS


GAIN_SETS_TEXT = {
    "paper": "Table 5",
    "sampled": f"Table 5 with K_λ = {K_LAMBDA_SAMPLED}",
    "tuned": "results/tuned_gains.json",
}


def _gains(which: str, tuned_path: Path) -> Gains:
    if which == "paper":
        return Gains.paper()
    if which == "sampled":
        return replace(Gains.paper(), K_lambda=(K_LAMBDA_SAMPLED,))
    return load_gains(tuned_path, "robust")


def _options(row: Row) -> EngineOptions:
    kw = dict(row.engine)
    casc = kw.pop("cascade", None)
    opts = EngineOptions(**kw)
    if casc:
        opts = replace(opts, cascade=replace(opts.cascade, **casc))
    return opts


def _key(row: Row, gains: Gains, sources: str) -> str:
    # the term-free rows keep the key material they had before the null-space field existed
    fields = {k: v for k, v in row.__dict__.items() if not (k == "null_space" and v == "off")}
    return f"{row.key}-" + digest({"row": fields, "gains": gains.to_dict(), "condition": CONDITION}, sources,
                                  length=16)


# ----------------------------------------------------------------------------- running / caching
def _save(cache: ArrayCache, key: str, res, failure) -> None:
    meta = {"dt": res.dt, "wall_s": res.wall_s, "failure": failure, "provenance": res.provenance,
            "kind": "engine" if isinstance(res, EngineResult) else "casadi",
            "stride": getattr(res, "stride", 1)}
    cache.put(key, dict(res.data), meta)


def _load(cache: ArrayCache, key: str):
    hit = cache.get(key)
    if hit is None:
        return None
    data, meta = hit
    if meta["kind"] == "engine":
        res = EngineResult(data=data, dt=meta["dt"], stride=meta["stride"], provenance=meta["provenance"],
                           wall_s=meta["wall_s"], failure=meta["failure"])
    else:
        res = SimResult(data=data, x=np.zeros((0, 0)), dt=meta["dt"], provenance=meta["provenance"],
                        wall_s=meta["wall_s"])
    return res, meta["failure"]


def _run(row: Row, gains: Gains, backend: str):
    sc = Scenario.paper(CONDITION)
    # with the term: its default gains, desired heading = the heading at t = 0 (docs/control.md, "Null space")
    ns_gains = NullSpaceGains(psi_d=float(sc.initial.theta)) if row.null_space != "off" else None
    ctrl = with_null_space(make_controller("robust", gains), row.null_space, ns_gains)
    if row.sim == "casadi":
        loop = ClosedLoop(ctrl, sc, SimOptions(plant=row.plant))
        try:
            return loop.run(backend), None
        except FloatingPointError as exc:
            raise RuntimeError(f"CasADi row {row.key} diverged: {exc}") from None
    loop = EngineLoop(ctrl, sc, _options(row))
    try:
        return loop.run(), None
    except EngineDiverged as exc:
        return exc.result, str(exc)


def _finish(fig, title: str, path: Path, dpi: int = 110) -> None:
    """Title and layout, then the figure written through a temporary file (a killed study leaves
    no half image)."""
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format=path.suffix.lstrip("."))
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def _style(i):
    return {"lw": 1.1 if i == 0 else 0.9, "alpha": 1.0 if i == 0 else 0.85, "color": f"C{i}"}


def fig8(runs, out):
    fig, ax = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    names = (("right wheel θ̇_R", 1), ("left wheel θ̇_L", 0), ("joint 1 θ̇_1", 2), ("joint 2 θ̇_2", 3))
    for a, (name, j) in zip(ax.flat, names):
        for i, (label, res) in enumerate(runs):
            a.plot(res.t, res.nu[:, j], label=label, **_style(i))
        a.set_ylabel(f"{name} (rad/s)")
        a.grid(alpha=0.3)
    for a in ax[1]:
        a.set_xlabel("t (s)")
    ax[0, 0].legend(fontsize=7)
    _finish(fig, "Joint velocities, CasADi vs MuJoCo (cf. paper Fig. 8)", out)


def fig9(runs, out):
    fig, ax = plt.subplots(2, 2, figsize=(11, 6.5))
    for i, (label, res) in enumerate(runs):
        v, w = platform_velocity(res)
        ax[0, 0].plot(res.t, v, label=label, **_style(i))
        ax[0, 1].plot(res.t, w, label=label, **_style(i))
        ax[1, 0].plot(res.t, res.q[:, 2], label=label, **_style(i))
        ax[1, 1].plot(res.q[:, 0], res.q[:, 1], label=label, **_style(i))
        if isinstance(res, EngineResult) and np.isfinite(res.v_cmd).any():
            ax[0, 0].plot(res.t, res.v_cmd, ":", lw=0.8, color=f"C{i}", label=f"{label}: command after limiter")
    for a, yl in zip(ax.flat, ("linear velocity v (m/s)", "angular velocity ω (rad/s)", "heading θ (rad)",
                               "y (m)")):
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    for a in (ax[0, 0], ax[0, 1], ax[1, 0]):
        a.set_xlabel("t (s)")
    ax[1, 1].set_xlabel("x (m)")
    ax[1, 1].set_aspect("equal", adjustable="datalim")
    ax[0, 0].legend(fontsize=6)
    _finish(fig, "Platform: velocities, heading and COG path (cf. paper Fig. 9)", out)


def fig10(runs, out):
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for a, (name, j) in zip(ax, (("X^w", 2), ("Y^w", 0), ("Z^w", 1))):
        a.plot(runs[0][1].t, runs[0][1].X_d[:, j], "k--", lw=1.2, label="desired")
        for i, (label, res) in enumerate(runs):
            a.plot(res.t, res.X_T[:, j], label=label, **_style(i))
        a.set_ylabel(f"tip along {name} (m)")
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("t (s)")
    ax[0].legend(fontsize=7)
    _finish(fig, "End-effector position vs desired (cf. paper Fig. 10)", out)


def fig_force(runs, out):
    fig, ax = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    ax[0].plot(runs[0][1].t, runs[0][1].lambda_d, "k--", lw=1.2, label="λ_d")
    for i, (label, res) in enumerate(runs):
        ax[0].plot(res.t, res.lambda_h, label=label, **_style(i))
        ax[1].plot(res.t, res.lambda_d - res.lambda_h, label=label, **_style(i))
    ax[0].set_ylabel("normal force λ_h (N)")
    ax[1].set_ylabel("λ_d − λ_h (N)")
    ax[0].set_ylim(-0.1, 1.0)
    ax[1].set_ylim(-0.5, 0.5)
    for a in ax:
        a.grid(alpha=0.3)
        a.set_xlim(2.5, 9.5)
    ax[1].set_xlabel("t (s)")
    ax[0].legend(fontsize=7)
    _finish(fig, "Contact force vs desired (engine: tip/wall contact force)", out)


def fig11(engine_runs, surface, out):
    fig, ax = plt.subplots(4, len(engine_runs), figsize=(6 * len(engine_runs), 9), sharex=True, squeeze=False)
    names = ("right wheel τ_R", "left wheel τ_L", "joint 1 τ_1", "joint 2 τ_2")
    cols = (1, 0, 2, 3)
    for c, (label, res) in enumerate(engine_runs):
        tm = res.model_torques(surface)
        for r, (name, j) in enumerate(zip(names, cols)):
            a = ax[r, c]
            a.plot(res.t, res.tau[:, j], lw=0.8, label="measured (applied at the joint)")
            a.plot(res.t, tm[:, j], lw=0.8, alpha=0.8, label="casmm model from the measured motion")
            if "cascade" in label:
                a.plot(res.t, res.tau_ctrl[:, j], lw=0.7, alpha=0.7, label="controller τ from the measurements")
            lim = 4 if j < 2 else 11
            a.set_ylim(-lim, lim)
            a.set_ylabel(f"{name} (N m)")
            a.grid(alpha=0.3)
        ax[0, c].set_title(label, fontsize=9)
        ax[-1, c].set_xlabel("t (s)")
        ax[0, c].legend(fontsize=6)
    _finish(fig, "Measured torques vs the torques casmm's model computes from the engine's motion (cf. Fig. 11)",
            out, 100)


# ----------------------------------------------------------------------------- report
def _f(v, digits=4):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—"
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e5):
        return f"{v:.2e}"
    return f"{v:.{digits}g}"


TABLE_HEADER = ("gains", "configuration", "ran (s)", "RMSE_p X^w (m)", "Y^w", "Z^w", "RMSE_f (N)",
                "TV τ_L (N m)", "TV τ_R", "TV τ_1", "TV τ_2", "TEC (J)", "max slip (m/s)",
                "max penetration (m)", "contact lost (s)", "real-time factor")


def _table(rows, metrics) -> str:
    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|" + "---|" * len(TABLE_HEADER)]
    for row in rows:
        m = metrics.get(row.key)
        if m is None:
            continue
        ran = _f(m["completed_s"], 4) + ("" if not m["failure"] else " ✗")
        vals = [GAIN_SETS_TEXT[row.gains], row.label, ran] + [_f(m[k]) for k in (
            "rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2", "tec", "max_slip",
            "max_penetration", "contact_lost_s", "real_time_factor")]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


NULL_SPACE_HEADER = ("configuration", "heading range (rad)", "max null speed (rad/s)",
                     "RMS heading − task plant's (rad)", "max |heading − task plant's| (rad)", "RMSE_p X^w (m)", "Y^w",
                     "Z^w", "RMSE_f (N)", "TEC (J)", "max slip (m/s)")


def _null_space_table(metrics) -> str:
    """Each null-space row under its term-free counterpart (and CasADi's task plant, the reference heading)."""
    lines = ["| " + " | ".join(NULL_SPACE_HEADER) + " |", "|" + "---|" * len(NULL_SPACE_HEADER)]
    labels = {r.key: r.label for r in _rows(False)}
    order = ["casadi-task"]
    for ns_key, ref_key in NULL_SPACE_REFERENCE.items():
        order += [k for k in (ref_key, ns_key) if k not in order]
    for key in order:
        m = metrics.get(key)
        if m is None:
            continue
        ran = "" if not m["failure"] else f" (✗ stopped at {_f(m['completed_s'], 4)} s)"
        vals = [labels[key] + ran] + [_f(m[k]) for k in (
            "heading_range", "max_null_speed", "rms_heading_deviation", "max_heading_deviation", "rmse_x", "rmse_y",
            "rmse_z", "rmse_f", "tec", "max_slip")]
        lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def _ratio(metrics, key, ref_key, name) -> str:
    a, b = metrics.get(key), metrics.get(ref_key)
    if a is None or b is None or not a[name] > 0:
        return "—"
    return f"{b[name] / a[name]:.1f}"


def _failures(rows, metrics) -> str:
    out = []
    for row in rows:
        m = metrics.get(row.key)
        if m and m["failure"]:
            out.append(f"- **{GAIN_SETS_TEXT[row.gains]}, {row.label}**: {m['failure'].split(': ', 1)[-1]} "
                       f"— {m['failure'].split(' (')[0].replace('engine run failed at ', 'stopped at ')}.")
    return "\n".join(out) if out else "- none"


def write_report(out: Path, rows, metrics, extra) -> None:
    g = {k: metrics.get(k) for k in [r.key for r in rows]}

    def val(key, name, digits=3):
        m = g.get(key)
        return "—" if m is None else _f(m[name], digits)

    res_t, res_c = extra.get("residual_torque"), extra.get("residual_cascade")
    res_2k = extra.get("residual_torque_2k")

    def early(key):
        m = g.get(key)
        return "—" if m is None else " / ".join(_f(x, 3) for x in m["rmse_p_0_7"])

    def resid(r, part):
        return "—" if r is None else ", ".join(_f(x, 2) for x in r[part])

    text = f"""# Engine validation: the paper's Gazebo study redone in MuJoCo

Generated by `python studies/engine_validation.py --out results` (docs/engine.md, "Closed loops").
Scenario: the paper's condition 1 (Table 3 trajectory, 0.5×
the Section 4 disturbance, 12 s), Table 5 initial state, MuJoCo {extra.get('mujoco', '?')}. Every row uses
the same controller code: `casmm.control.function.controller_function` wraps `RobustController.law` in one
CasADi Function; ClosedLoop integrates the same law (equality tested in tests/engine/test_loop.py).

Engine settings (docs/engine.md, "Closed loops"): rolling scene with the compensated mass model, wheels
on a μ = 1 floor, frictionless compliant wall at x = 2 m (face at 2.01 m for the 1 cm tip sphere), engine
step = control period, controller at 1 kHz (2 kHz where stated), zero-order hold, actuator limits
3 N m per wheel and 10 N m per arm joint, disturbance applied as forces and as runtime mass/damping
changes. `algebraic` force: the controller's force loop is solved inside each step (what Simulink and
`casmm simulate` do, not implementable on hardware); `delayed`: the controller sees the contact force
of the previous 1 ms step. Cascade: velocity command = casmm's joint-space model (6) driven by the
controller's torque at the measured state, rate limits 2.5 m/s², 3.5 rad/s², wheel velocity PID,
arm position PID, arm velocity limit 20 rad/s.

## Table

RMSE_p per world axis, RMSE_f, TV_τ and TEC as Table 6 (1 ms samples over the run); max slip = largest
|(39)| (lateral velocity of the axle midpoint, m/s); max penetration of the tip into the wall. ✗ = the
run stopped early (robot tipped over or torques exploded): its metrics cover the part that ran.

{_table([r for r in rows if r.null_space == "off"], metrics)}

Runs that stopped:

{_failures(rows, metrics)}

## What differs, and why

**1. The paper's initial transient does not fit a rolling robot.** With Table 5's gains and the
0.15 m initial error, the CasADi run asks for τ = (39.2, −7.1, −77.7, −125) N m at t = 0 and
accelerates the platform at ~60 m/s². A wheel on a μ = 1 floor carries 42 N, i.e. at most 4.6 N m of
traction, and the support polygon tips the robot beyond ~5 m/s². Without actuator limits the
wheels spin and the robot leaves the floor after 0.22 s (tests/engine/test_loop.py holds this); with
the limits the engine saturates for the first ~0.5 s and the tip arrives later. This is most of the
RMSE_p difference: torque mode {val('torque', 'rmse_x')} / {val('torque', 'rmse_y')} / {val('torque', 'rmse_z')} m
(X/Y/Z) against {val('casadi-task', 'rmse_x')} / {val('casadi-task', 'rmse_y')} / {val('casadi-task', 'rmse_z')} m in
CasADi; after 1.5 s the engine's tip is within 1 cm of the desired point (Fig. 10).

**2. Table 5's gains need more than a 1 kHz zero-order hold.** ClosedLoop evaluates the law inside
every RK4 stage, i.e. as a continuous-time controller. On the joint plant its fastest closed-loop mode
is a real eigenvalue of ≈ −2500 s⁻¹ (`ClosedLoop.stability`: |λ| Δt = 2.48 at 1 ms), set by the x-axis
damping k_3 = 468 N s/m acting through the arm's ~0.03 kg m² yaw inertia. A sampled controller is
unstable when |λ| Δt > 2, so at 1 kHz the arm and wheel torques chatter between the actuator limits
in bursts (2.4–3.0 s in free motion, 7.6–9.0 s in contact: a bounded limit cycle). At 2 kHz
(|λ| Δt = 1.24) the free-motion burst is gone; the contact bursts at 7.6–9.0 s (the fast part of the
Y^w sweep) remain at both rates, and at 2 kHz the tip even bounces there (contact lost
{val('torque-2k', 'contact_lost_s')} s against {val('torque', 'contact_lost_s')} s, hence its larger RMSE_f,
Fig. `engine_force.png`). That is the TV_τ column: 1 kHz {val('torque', 'tv_tau1')} N m on τ_1 against
{val('torque-2k', 'tv_tau1')} at 2 kHz and {val('casadi-task', 'tv_tau1')} in CasADi. The tip still tracks,
because the chatter is at 500 Hz and the robot filters it.

**3. The paper's force gain K_λ = 12250 needs the algebraic force loop.** MuJoCo's wall contact passes
a fraction d ≈ 0.9–0.95 (solimp) of a push into the contact force within the same step, so with the
force of the previous step the loop λ_k ≈ −d K_λ λ_(k−1) + … has a pole near −11600: the tip first
touches the wall at {val('torque-delayed', 'first_contact_s', 4)} s and the torque mode with `delayed`
force tips the robot over at {val('torque-delayed', 'completed_s', 4)} s (cascade:
{val('cascade-delayed', 'completed_s', 4)} s). ClosedLoop's own `delayed` and `filtered` force
measurements diverge at 3.00 s for the same reason. Solved algebraically inside the step, as in
Simulink, the engine tracks the force about as well as CasADi (RMSE_f {val('torque', 'rmse_f')} N against
{val('casadi-task', 'rmse_f')} N; the engine's wall is real, so its contact starts at
{val('torque', 'first_contact_s', 4)} s, before the scheduled T1 = 3 s, and the tip stays on it except for
{val('torque', 'contact_lost_s')} s). With K_λ = {K_LAMBDA_SAMPLED} (pole −0.47) the delayed loop is stable
but does not track the force (RMSE_f {val('s-torque-delayed', 'rmse_f')} N torque, {val('s-cascade-delayed',
'rmse_f')} N cascade), and neither does CasADi with that gain ({val('s-casadi-task', 'rmse_f')} N): what
the law leaves uncompensated along the wall normal (the third row of (14): coupling with the tangential
accelerations, N_ST, the disturbance) reaches the force divided by 1 + K_λ. The paper's K_λ does that
job, and it needs the exact force loop to do it.

**4. The cascade.** The controller's torque becomes a velocity command through casmm's model
(ν_cmd integrates M_j⁻¹(τ − C_j ν − N_j + J_jtᵀ A_aᵀ λ_meas) at the measured state); the platform part
is rate-limited and tracked by a wheel velocity PID, the arm part is integrated to joint angles tracked
by a position PID. Position tracking is then close to torque mode (RMSE_p {val('cascade', 'rmse_x')} /
{val('cascade', 'rmse_y')} / {val('cascade', 'rmse_z')} m) and the torques are smooth, because the PIDs, not
the stiff law, produce them (TV τ_1 {val('cascade', 'tv_tau1')} N m against {val('torque', 'tv_tau1')} in
torque mode). The commanded accelerations never exceed the limits (largest {val('cascade',
'max_accel_cmd')} m/s², {val('cascade', 'max_alpha_cmd')} rad/s²) and the arm stays below 20 rad/s
(largest {val('cascade', 'max_arm_velocity')} rad/s). The *measured* platform accelerations (1 ms
differences of the engine's v and ω) do not: {val('cascade', 'max_accel')} m/s² and
{val('cascade', 'max_alpha')} rad/s² during the saturated start, where the arm's reaction (±10 N m) and
the wheel slip push a platform whose wheel servo has 3 N m; {val('cascade', 'max_accel_free')} m/s² and
{val('cascade', 'max_alpha_free')} rad/s² in free motion from 1 to 2.9 s; and the yaw rate jumps again at
the wall impacts (contact onset and release). The limiter bounds what is commanded, not what the floor
and the arm do. With the paper's K_λ the cascade needs the algebraic force too: the model's response
to the force error, (1 + K_λ)(λ_d − λ) through M_j⁻¹, is an admittance with a 12251× gain.

**5. Halving the linear velocity command (the paper's Gazebo setting).** casmm offers it
(`CascadeSettings.linear_command_scale = 0.5`, `casmm engine --half-linear-command`) but does not use it
by default. Up to 7 s it changes little (RMSE_p X/Y/Z over [0, 7) s: {early('cascade-half')} m halved
against {early('cascade')} m), because the
model-integrated command carries the controller's integral action and the outer loop asks for twice
the velocity. But the platform always runs behind the model, the arm makes up the difference, and in
the fast part of the Y^w sweep (7–9 s, 0.9 m/s) joint 2 saturates, the heading is lost and the run ends
at {val('cascade-half', 'completed_s', 4)} s. The paper needed the halving for an open-loop replay of the
Simulink velocities on a platform with acceleration limits; with the engine's state fed back it is a
loss of loop gain, not a fix.

**6. Slip and penetration.** The nonholonomic constraint is not imposed in the engine: the residual of
(39) reaches {val('torque', 'max_slip')} m/s in torque mode and {val('cascade', 'max_slip')} m/s in cascade
mode, in both cases during the saturated start, against {val('casadi-task', 'max_slip')} in CasADi where (39)
holds by construction. The tip's largest penetration into the wall is {val('torque', 'max_penetration')} m
(torque) and {val('cascade', 'max_penetration')} m (cascade). CasADi's scheduled contact has no wall before
T1: its tip passes x = 2 m by {val('casadi-task', 'max_penetration')} m during the approach, which the
engine's wall stops (that is the "max penetration" of the CasADi row).

**7. Fig. 11 check.** τ_model = M_j θ̈_j + C_j θ̇_j + N_j + d_j − J_jtᵀ A_aᵀ λ_h from
`model_functions()` with the plant's true parameters of each step and θ̈_j by forward differences of
the engine's velocities over the control period (the acceleration the engine applied under the held
torque). RMS of measured − model in free motion after 0.5 s (τ_L, τ_R, τ_1, τ_2), N m, with the RMS
of the applied torques in brackets: torque 1 kHz {resid(res_t, 'free')} ({resid(res_t, 'applied_free')});
torque 2 kHz {resid(res_2k, 'free')} ({resid(res_2k, 'applied_free')}); cascade {resid(res_c, 'free')}
({resid(res_c, 'applied_free')}). In contact: torque 1 kHz {resid(res_t, 'contact')}, 2 kHz
{resid(res_2k, 'contact')}, cascade {resid(res_c, 'contact')}.

- Where the torques are smooth (cascade; torque mode outside the chatter bursts, e.g. 1.0–2.3 s:
  0.035, 0.023, 1e-4, 3e-5 N m) the residual is the wheels' first-moment Coriolis term of the
  compensated mass model: tests/engine/test_loop.py shows it equals `mass_model_difference` and
  that with `mass_model="lumped"` the residual drops to 2e-3 N m.
- During the 1 kHz chatter bursts the wheel torque alternates ±3 N m every step. The floor contact is a
  soft constraint with a 4 ms time constant and does not transmit a 500 Hz alternation: the wheel
  spins against its own small inertia (slip), its measured acceleration is large, and casmm's model,
  which assumes rolling and so multiplies it by the reflected platform inertia, computes torques of
  several N m. That residual (5.6 N m RMS on τ_L) is the slip, not a model error; at 2 kHz it is gone.
- In contact the residual is the compliant wall: λ_h is the average over the step of a force that
  changes within it.

The paper's Fig. 11 compares the same two quantities for its cascade and finds the same shape with
different magnitudes, for the reason it gives: the low-level loops, not the controller, produce the
measured torques (the controller's own τ from the measurements is the third line of the cascade
column: it differs from the applied torque most at the contact transitions).

**8. The null-space term in the engine (issue 12).** The same term casmm adds to the law on option
(`casmm engine --null-space damp`, docs/control.md "Null space") closes the loop here through the same
controller Function. In CasADi's joint plant it removes the self-motion: heading range
{val('casadi-joint', 'heading_range')} → {val('ns-casadi-joint', 'heading_range')} rad (task plant
{val('casadi-task', 'heading_range')} rad). The engine does not show that drift to begin with: without the
term the heading range is {val('torque', 'heading_range')} rad (torque) and {val('cascade', 'heading_range')}
rad (cascade), close to the task plant's, so the heading *range* can only fall to
{val('ns-torque', 'heading_range')} / {val('ns-cascade', 'heading_range')} rad with `damp`. What the term
removes in the engine is the heading's excursion from the task plant's heading: its RMS falls
{_ratio(metrics, 'ns-torque', 'torque', 'rms_heading_deviation')}× in torque mode
({val('torque', 'rms_heading_deviation')} → {val('ns-torque', 'rms_heading_deviation')} rad) and
{_ratio(metrics, 'ns-cascade', 'cascade', 'rms_heading_deviation')}× in cascade mode
({val('cascade', 'rms_heading_deviation')} → {val('ns-cascade', 'rms_heading_deviation')} rad). The largest
null-space speed, reached in the saturated start, hardly changes. Simulated, condition 1, 12 s:

{_null_space_table(metrics)}

Figures: `engine_fig8_joint_velocities.png`, `engine_fig9_platform.png`, `engine_fig10_tip.png`,
`engine_force.png`, `engine_fig11_torques.png`.
"""
    atomic_write_text(out / "engine_validation.md", text)


def write_benchmark(out: Path, bench: dict) -> None:
    lines = ["| simulator | configuration | simulated (s) | wall, loop only (s) | real-time factor | setup (s) |",
             "|---|---|---|---|---|---|"]
    for b in bench["rows"]:
        lines.append(f"| {b['simulator']} | {b['config']} | {b['sim_s']:.3g} | {b['wall_s']:.3g} | "
                     f"{b['sim_s'] / b['wall_s']:.3g} | {b['setup_s']:.3g} |")
    text = f"""## Engine closed loop vs casmm simulation (real-time factor)

Generated by `python studies/engine_validation.py --out results`. Same scenario for every row: the
paper's condition 1, 12 s of simulated time at 1 ms, robust controller with Table 5 gains. Real-time
factor = simulated seconds per wall-clock second of the loop itself; setup = building the Functions,
compiling (when compiled) and loading the scene. Measured on {bench['cpu']} while the machine was
shared (load average {bench['load']}), so treat the numbers as ±20 %.

{chr(10).join(lines)}

The MuJoCo loop is a Python loop around `mj_step1`/`mj_step2` at 1 kHz: the controller Function is
called through CasADi's buffer interface (~1.5 µs per call), the engine's physics costs ~20 µs per
step and the Python bookkeeping of the loop (state reads, contact force, logging) the rest. In
contact the `algebraic` force loop adds ~4 `mj_forward` evaluations per step. The casmm simulation is
one `mapaccum` Function over the 12,000 steps (RK4 with the controller in every stage), so its
cost is the arithmetic alone.
"""
    atomic_write_text(out / "benchmarks_engine.md", text)


def _bench(tuned_unused=None) -> dict:
    import os
    import platform

    from casmm.compiled import compiler_available

    rows = []
    backend = "compiled" if compiler_available() else "vm"
    sc = Scenario.paper(CONDITION)
    for plant in ("task", "joint"):
        t0 = time.perf_counter()
        loop = ClosedLoop(make_controller("robust"), sc, SimOptions(plant=plant))
        loop.horizon_function(backend)
        setup = time.perf_counter() - t0
        res = loop.run(backend)
        rows.append({"simulator": f"casmm ClosedLoop.run (`{backend}`)", "config": f"{plant} plant, RK4",
                     "sim_s": len(res.t) * res.dt, "wall_s": res.wall_s, "setup_s": setup})
    for label, opts in (("torque, 1 kHz, algebraic force", EngineOptions()),
                        ("torque, 1 kHz, delayed force, K_λ = 0.5", EngineOptions(force_measurement="delayed")),
                        ("cascade, 1 kHz, algebraic force", EngineOptions(mode="cascade"))):
        gains = replace(Gains.paper(), K_lambda=(K_LAMBDA_SAMPLED,)) if "0.5" in label else Gains.paper()
        t0 = time.perf_counter()
        loop = EngineLoop(make_controller("robust", gains), sc, opts)
        setup = time.perf_counter() - t0
        try:
            res = loop.run()
        except EngineDiverged as exc:
            res = exc.result
        rows.append({"simulator": "MuJoCo closed loop (`casmm.engine.loop`)", "config": label,
                     "sim_s": res.duration, "wall_s": res.wall_s, "setup_s": setup})
    try:
        load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "?"
    return {"rows": rows, "cpu": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "load": load}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results", help="output folder (default results)")
    ap.add_argument("--fresh", action="store_true", help="ignore cached runs")
    ap.add_argument("--no-bench", action="store_true", help="skip results/benchmarks_engine.md")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    import mujoco

    from casmm.compiled import compiler_available
    from casmm.model.surfaces import Plane

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tuned_path = ROOT / "results" / "tuned_gains.json"
    rows = _rows(tuned_path.exists())
    backend = "compiled" if compiler_available() else "vm"
    metrics, runs = {}, {}
    t_start = time.perf_counter()
    extra = {"mujoco": mujoco.__version__}
    cache = ArrayCache(CACHE)
    sources = source_digest(ROOT, SOURCES)
    say = None if args.quiet else (lambda msg: print(f"engine_validation: {msg}", file=sys.stderr, flush=True))
    prog = Progress(len(rows), say, "rows")
    for row in rows:
        gains = _gains(row.gains, tuned_path)
        key = _key(row, gains, sources)
        t0 = time.perf_counter()
        hit = None if args.fresh else _load(cache, key)
        if hit is not None:
            (res, failure), how = hit, "cached"
        else:
            res, failure = _run(row, gains, backend)
            _save(cache, key, res, failure)
            how = "ran"
        runs[row.key] = res
        metrics[row.key] = validation_metrics(res, failure)
        if "casadi-task" in runs:  # the paper's plant: the heading the task asks for (rows come after it)
            metrics[row.key].update(heading_deviation(res, runs["casadi-task"]))
        m = metrics[row.key]
        prog.step(f"{row.gains:8s} {row.key:18s} {how:6s} {time.perf_counter() - t0:6.1f} s  "
                  f"rmse_x={m['rmse_x']:.4f} rmse_f={m['rmse_f']:.4g} ran {m['completed_s']:.3f} s"
                  + (f"  [{failure}]" if failure else ""))
        atomic_write_text(out / "engine_validation.json", json.dumps(
            {"condition": CONDITION, "rows": {r.key: {"label": r.label, "gains": GAIN_SETS_TEXT[r.gains],
                                                      **metrics[r.key]} for r in rows if r.key in metrics}},
            indent=2, default=float))
        write_report(out, rows, metrics, extra)
    surface = Plane(2.0)
    if not runs["torque"].failure:
        extra["residual_torque"] = torque_residuals(runs["torque"], surface)
    if not runs["cascade"].failure:
        extra["residual_cascade"] = torque_residuals(runs["cascade"], surface)
    if not runs["torque-2k"].failure:
        extra["residual_torque_2k"] = torque_residuals(runs["torque-2k"], surface)
    write_report(out, rows, metrics, extra)
    trio = [("CasADi (task plant)", runs["casadi-task"]), ("MuJoCo torque, 1 kHz", runs["torque"]),
            ("MuJoCo cascade", runs["cascade"])]
    fig8(trio, out / "engine_fig8_joint_velocities.png")
    fig9(trio + [("MuJoCo cascade, linear command halved", runs["cascade-half"])], out / "engine_fig9_platform.png")
    fig10(trio, out / "engine_fig10_tip.png")
    fig_force(trio + [("MuJoCo torque, 2 kHz", runs["torque-2k"])], out / "engine_force.png")
    fig11([("MuJoCo torque, 1 kHz, algebraic force", runs["torque"]),
           ("MuJoCo torque, 2 kHz, algebraic force", runs["torque-2k"]),
           ("MuJoCo cascade, algebraic force", runs["cascade"])], surface, out / "engine_fig11_torques.png")
    if not args.no_bench:
        write_benchmark(out, _bench())
    print(f"wrote {out}/engine_validation.md and figures in {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    from casmm.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, "engine_validation"))
