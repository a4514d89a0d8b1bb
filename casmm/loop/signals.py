"""The one table of logged signals: every per-step signal a closed loop records, with its size.

Each loop logs a subset, in a fixed order, as a tuple of ``(name, size)`` drawn from
:data:`SIGNALS`:

* :data:`OUTPUTS` — the continuous loop (:class:`~casmm.loop.continuous.ClosedLoop`), one output
  of its step Function per entry, and every field of a :class:`~casmm.loop.continuous.SimResult`;
* :data:`LOOP_OUTPUTS` — the sampled-data loop (:class:`~casmm.loop.sampled.SampledLoop`), the
  rows of its ``y`` output (and of the C export's ``CASMM_Y_*`` offsets);
* :data:`ENGINE_EXTRA` — what the independent-engine loop logs on top of :data:`OUTPUTS`;
* :data:`DESIRED_SIZES` — the sizes of the reference signals
  :data:`casmm.scenario.DESIRED_OUTPUTS` (Table 3), in that order.

A name means the same signal (and unit) in every loop; :func:`table` builds a tuple from names
and :func:`offsets` the row offsets of a stacked vector.
"""

from __future__ import annotations

from casmm.params import PARAM_NAMES
from casmm.scenario import DESIRED_OUTPUTS

__all__ = ["SIGNALS", "OUTPUTS", "LOOP_OUTPUTS", "ENGINE_EXTRA", "DESIRED_SIZES", "table", "offsets", "width"]

#: name -> size of every logged signal (units in docs/simulation.md and docs/export.md).
SIGNALS: dict[str, int] = {
    # time, actuation, contact force
    "t": 1,              # s, start of the step
    "tau": 4,            # N m, (tau_L, tau_R, tau_1, tau_2) applied to the plant
    "lambda_h": 1,       # N, contact force (> 0 is a push of the wall)
    "lambda_meas": 1,    # N, what the controller saw as the force
    "lambda_c": 1,       # N, the controller's force command (its "lambda_c" signal)
    # configuration and task space
    "X_T": 3, "u": 3,    # m, tip in the world frame; reduced coordinates (12)
    "q": 5, "nu": 4,     # configuration (m, m, rad x3) and combined joint velocities (rad/s)
    "e0": 3,             # m s, controller state (zeros for a law without one)
    "contact": 1,        # contact flag (0/1)
    "Theta": 1,          # holonomic constraint residual (m)
    "nonholonomic": 1,   # A_v q' (m/s), zero up to round-off
    "gap_before": 1, "vn_before": 1,   # gap u2 (m) and u2' (m/s) before the onset projection
    "gap_end": 1, "vn_end": 1,         # the same at the end of a sampled step
    # the reference (Table 3): DESIRED_OUTPUTS
    "X_d": 3, "Xdot_d": 3, "Xddot_d": 3, "u_d": 3, "udot_d": 3, "uddot_d": 3, "lambda_d": 1, "contact_phase": 1,
    # logged by the independent-engine loop only
    "tau_ctrl": 4, "engine_contact": 1, "penetration": 1, "slip_long": 1, "v": 1, "omega": 1, "v_cmd": 1,
    "omega_cmd": 1, "nu_cmd": 4, "theta_cmd": 2, "force_iters": 1, "p_true": len(PARAM_NAMES), "d_ext": 5,
}


def table(*names: str) -> tuple[tuple[str, int], ...]:
    """``((name, size), ...)`` of ``names`` from :data:`SIGNALS`, in the order given."""
    return tuple((n, SIGNALS[n]) for n in names)


def offsets(signals) -> dict[str, tuple[int, int]]:
    """``name -> (row offset, size)`` of ``signals`` stacked in order into one vector."""
    off, out = 0, {}
    for name, size in signals:
        out[name] = (off, size)
        off += size
    return out


def width(signals) -> int:
    """Total size of ``signals`` stacked into one vector."""
    return sum(s for _, s in signals)


#: Per-step outputs of the continuous loop (besides the accumulated state), in order.
OUTPUTS = table("t", "tau", "lambda_h", "lambda_d", "X_T", "X_d", "u", "u_d", "q", "nu", "e0", "contact", "Theta",
                "nonholonomic", "gap_before", "vn_before")

#: Per-sample outputs ``y`` of the sampled-data loop, in order.
LOOP_OUTPUTS = table("t", "tau", "lambda_h", "lambda_meas", "lambda_c", "lambda_d", "X_T", "X_d", "u", "u_d", "q",
                     "nu", "e0", "contact", "Theta", "nonholonomic", "gap_end", "vn_end")

#: What the engine loop logs per control step besides :data:`OUTPUTS`, in order.
ENGINE_EXTRA = table("tau_ctrl", "lambda_meas", "engine_contact", "penetration", "slip_long", "v", "omega", "v_cmd",
                     "omega_cmd", "nu_cmd", "theta_cmd", "force_iters", "p_true", "d_ext")

#: Sizes of the reference signals, keyed (and ordered) as :data:`casmm.scenario.DESIRED_OUTPUTS`.
DESIRED_SIZES: dict[str, int] = {k: SIGNALS[k] for k in DESIRED_OUTPUTS}
