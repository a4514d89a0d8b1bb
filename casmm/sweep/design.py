"""A sweep spec's design (docs/sweep.md, "A sweep of your robot"): reading the spec's ``design`` entry,
its ``condition`` among the design's, and the checks, before any work, that the sweep's loop models
the design's sensor and limits. :mod:`casmm.sweep.spec` calls these; :mod:`casmm.sweep.run` builds
the scenario and loops from the design.
"""

from __future__ import annotations

import math
from pathlib import Path

from casmm.errors import ConfigError

__all__ = ["spec_design", "spec_condition", "spec_dt", "check_horizon", "condition_scales", "trajectory",
           "check_design_loop", "spec_design_entry"]


def spec_design(raw, source: str, base):
    """The spec's ``design`` entry as a :class:`~casmm.design.Design` (None when absent): ``"paper"``, a
    design file (a relative name is read from ``base``, the spec file's folder), the data of a design
    (:meth:`~casmm.design.Design.to_dict`, as :meth:`SweepSpec.to_dict` writes it) or a Design."""
    if raw is None:
        return None
    from casmm.design import Design, design_from_dict, resolve_design

    if isinstance(raw, Design):
        return raw
    try:
        if isinstance(raw, dict):
            return design_from_dict(raw, f"{source}.design")
        if not isinstance(raw, str) or not raw.strip() or "\0" in raw:
            got = raw[:40] if isinstance(raw, str) else raw
            raise ConfigError(f"expected 'paper', a design file name or a design table, got {got!r}")
        if raw != "paper" and base is not None and not Path(raw).is_absolute():
            raw = str(Path(base) / raw)   # a design next to the spec file
        return resolve_design(raw)
    except ConfigError as exc:
        raise ConfigError(f"{source}.design: {str(exc).strip().splitlines()[0]}") from None


def condition_scales(design, condition) -> tuple[float, float]:
    """``(ext_scale, unc_scale)`` of ``condition``: the paper's (0.5 or 8 for both) without a design, else
    the design's condition (0: undisturbed)."""
    if design is None:
        from casmm.scenario.conditions import PAPER_CONDITION_SCALES

        return PAPER_CONDITION_SCALES[condition], PAPER_CONDITION_SCALES[condition]
    c = design.condition(condition)
    return (0.0, 0.0) if c is None else (c.ext_scale, c.unc_scale)


def trajectory(design, horizon):
    """The desired trajectory of a sweep: Table 3 with ``horizon`` (the paper's without a design), else the
    design's (Table 3 moved to ``horizon`` on the design's surface when given)."""
    from casmm.scenario.trajectories import PaperTrajectory

    if design is None:
        return PaperTrajectory(*horizon) if horizon else PaperTrajectory()
    if horizon is None:
        return design.trajectory
    from casmm.design import table3_on

    return table3_on(design.surface, *horizon)


def spec_dt(raw: dict, dt: float, design, source: str) -> float:
    """The step of a sweep with a design: its sensor's period (a different ``dt`` in the spec is refused)."""
    if "dt" in raw and not math.isclose(dt, design.sensor.dt, rel_tol=1e-12):
        raise ConfigError(f"{source}.dt: {dt:g} s is not the design's control period {design.sensor.dt:g} s "
                          f"([sensor].rate = {design.sensor.rate:g} Hz); drop dt or change the design's rate")
    return design.sensor.dt


def check_horizon(design, source: str) -> None:
    """A spec's ``horizon`` moves Table 3; refused for a design's waypoint task."""
    from casmm.scenario.waypoints import WaypointTrajectory

    if design is not None and isinstance(design.trajectory, WaypointTrajectory):
        raise ConfigError(f"{source}.horizon: the design's trajectory is a waypoint task (its own times); "
                          f"a horizon moves Table 3 only: drop horizon or shorten the design's segments")


def spec_condition(raw: dict, design, source: str):
    """``condition`` with a design (default 2, or 1 for a design of one condition): 0 (undisturbed), a
    1-based index of its conditions, or a name (``"3"`` is read as 3 and ``"nominal"`` as 0, so one
    condition has one spelling in the digest)."""
    v = raw.get("condition", min(2, len(design.conditions)))
    if isinstance(v, str) and v.strip().isdigit():
        v = int(v.strip())
    elif v == "nominal":
        v = 0
    if isinstance(v, bool) or not isinstance(v, (int, str)):
        raise ConfigError(f"{source}.condition: expected 0, 1..{len(design.conditions)} or a name of the design's "
                          f"conditions {[c.name for c in design.conditions]}, got {v!r}")
    if isinstance(v, int) and not 0 <= v <= len(design.conditions):
        raise ConfigError(f"{source}.condition: {v} is not one of the design's conditions 1..{len(design.conditions)} "
                          f"({', '.join(c.name for c in design.conditions)}) or 0 (none)")
    try:
        design.condition(v)
    except ConfigError as exc:
        raise ConfigError(f"{source}.{str(exc).splitlines()[0]}") from None
    return v


def check_design_loop(design, variables: dict, kw: dict, source: str, support) -> None:
    """Refuse, before any work, a design whose sensor or limits the sweep's loop cannot model (one line)."""
    sampled = any(k in variables for k in ("delay", "rate", "wall_k"))
    s = design.sensor
    if not sampled:
        if kw.get("filter_tau") is not None:
            raise ConfigError(f"{source}.sampled.filter_tau: acts in the sampled loop only; this spec runs the "
                              f"continuous loop (add [sampled] delay = {max(s.delay, 1)})")
        try:
            design.continuous_options(kw["plant"], "scheduled", kw["substeps"])
        except ConfigError as exc:
            msg = str(exc).strip().splitlines()[0].removesuffix(": use the sampled loop")
            raise ConfigError(f"{source}.design: {msg}; a sweep runs the sampled loop when its spec has a [sampled] "
                              f"table: add [sampled] delay = {s.delay}") from None
        return
    delays = support(variables["delay"]) if "delay" in variables else [s.delay]
    compliant = "wall_k" in variables
    ftau = kw.get("filter_tau") if kw.get("filter_tau") is not None else s.filter_tau
    for d in delays:
        if d != 0:
            continue
        if ftau is not None:
            raise ConfigError(f"{source}.design: the design's force filter (filter_tau {ftau:g} s) needs a delay >= 1 "
                              f"in the sampled loop; the spec runs delay 0")
        if s.noise_std > 0:
            raise ConfigError(f"{source}.design: force noise needs a delay >= 1 in the sampled loop; the spec runs "
                              f"delay 0")
        if design.limits is not None and not compliant:
            raise ConfigError(f"{source}.design: the design's actuator limits need a delay >= 1 (or the compliant "
                              f"wall) in the sampled loop; the spec runs delay 0 on the rigid wall: draw delay >= 1, "
                              f"or drop [limits] from the design")


def spec_design_entry(path):
    """The ``design`` entry of a spec file or preset as written (a file name, ``"paper"``, or None), unread."""
    from casmm.sweep.spec import _read_raw

    raw, _, _ = _read_raw(path)
    entry = raw.get("design") if isinstance(raw, dict) else None
    return entry if isinstance(entry, str) or entry is None else "(a design table)"
