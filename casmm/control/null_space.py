"""The null-space (secondary-task) term: stabilise the self-motion the task-space laws leave free.

Both laws act through ``B_ST^+ = J_jt^T``-shaped maps of a task-space force, which have no
component in the 1-D null space of ``J_jt`` (4 joint rates ``nu``, 3 task coordinates). On the
joint-space plant (6) that null space is real: the platform can spin about the wall contact
while the tip keeps tracking (results/fidelity.md). This module adds, on option, a torque that
acts only there (docs/control.md, "Null space"):

    J_bar = M_j^-1 J^T (J M_j^-1 J^T)^-1,    N = I - J_bar J           (Khatib's dynamically
    tau_ns = B_j^-1 N^T tau_0                                            consistent projector)

so that the task acceleration it causes, ``J M_j^-1 B_j tau_ns = J M_j^-1 N^T tau_0``, is zero
for every ``tau_0`` (``B_j = I_4`` for this robot, eq. (6)). The secondary torque is

* ``damp``:    ``tau_0 = -k_ns M_j N nu`` — damps the null-space velocity ``N nu`` at the rate
  ``k_ns`` (1/s); ``N^T M_j N`` is symmetric positive semidefinite, so the term only removes
  energy: its power is ``-k_ns (N nu)^T M_j (N nu) <= 0``;
* ``heading``: ``tau_0 = -k_ns M_j N nu - k_psi wrap(theta - psi_d) c(q)``, with ``c^T nu =
  theta'`` (row 3 of ``S``): a spring on the platform heading towards ``psi_d`` (default: the
  heading at t = 0, the platform facing the wall as it started), through the null space only.

All terms use the controller's *nominal* model (``p``), like the laws themselves. ``J_jt``
depends on the geometry alone, so the decoupling is exact on the true plant too; ``M_j`` is
nominal, so on the perturbed plant the term leaks ``O(dM)`` into the task space.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from casmm.modes import NULL_SPACE_MODES, check_mode
from casmm._linalg import spd_solve
from casmm._validate import as_number
from casmm.control.base import ControlOutput, Controller, ControlSignals
from casmm.errors import ConfigError

__all__ = ["NullSpaceGains", "NullSpaceController", "with_null_space", "null_space_projector",
           "null_space_torque", "NULL_SPACE_LAYOUT"]

#: Entries the term appends to the runtime gain vector ``g`` (after the base law's): (name, size).
NULL_SPACE_LAYOUT = (("k_ns", 1), ("k_psi", 1), ("psi_d", 1))


@dataclass(frozen=True)
class NullSpaceGains:
    """Gains of the null-space term.

    Attributes
    ----------
    k_ns : float
        Damping rate of the null-space velocity (1/s), > 0.
    k_psi : float
        Heading stiffness (N m / rad), >= 0; used by ``heading`` only.
    psi_d : float
        Desired platform heading (rad); ``heading`` only. Default 0, the paper's initial heading
        (Table 5); builders that know the scenario pass its initial heading.
    """

    k_ns: float = 5.0
    k_psi: float = 20.0
    psi_d: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "k_ns", as_number("NullSpaceGains.k_ns", self.k_ns, positive=True))
        object.__setattr__(self, "k_psi", as_number("NullSpaceGains.k_psi", self.k_psi, nonnegative=True))
        object.__setattr__(self, "psi_d", as_number("NullSpaceGains.psi_d", self.psi_d))

    def to_dict(self) -> dict:
        return {name: [getattr(self, name)] for name, _ in NULL_SPACE_LAYOUT}

    @classmethod
    def from_dict(cls, data: dict, source: str = "null_space") -> "NullSpaceGains":
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: expected a JSON object with keys {[n for n, _ in NULL_SPACE_LAYOUT]}")
        unknown = set(data) - {n for n, _ in NULL_SPACE_LAYOUT}
        if unknown:
            raise ConfigError(f"{source}: unknown keys {sorted(unknown)}; expected a subset of "
                              f"{[n for n, _ in NULL_SPACE_LAYOUT]}")
        vals = {}
        for k, v in data.items():
            vals[k] = v[0] if isinstance(v, list) and len(v) == 1 else v
        return cls(**vals)


@dataclass(frozen=True)
class _CombinedGains:
    """The base law's gains followed by the null-space gains (one runtime vector ``g``)."""

    base: object
    null_space: NullSpaceGains

    def to_dict(self) -> dict:
        return {**self.base.to_dict(), **self.null_space.to_dict()}


def null_space_projector(q, p, model):
    """``N = I - J_bar J`` (4x4, SX) of the joint-space model with ``J = J_jt``, ``J_bar`` dynamically consistent."""
    J = model.J_jt(q, p)
    M = model.M_j(q, p)
    MinvJt = spd_solve(M, J.T)                                   # M^-1 J^T       (4x3)
    J_bar = spd_solve(J @ MinvJt, MinvJt.T).T                    # M^-1 J^T Lam   (4x3), Lam^-1 = J M^-1 J^T SPD
    return ca.SX.eye(4) - J_bar @ J


def null_space_torque(mode: str, q, nu, p, model, k_ns, k_psi=0, psi_d=0):
    """``tau_ns = N^T tau_0`` of ``mode`` (``damp`` or ``heading``), SX (4,); see the module docstring."""
    N = null_space_projector(q, p, model)
    M = model.M_j(q, p)
    tau0 = -k_ns * (M @ (N @ nu))
    if mode == "heading":
        c = model.S(q, p)[2, :].T                                # theta' = c^T nu
        e = q[2] - psi_d
        tau0 = tau0 - k_psi * ca.atan2(ca.sin(e), ca.cos(e)) * c  # the shortest way back, not unwinding turns
    return N.T @ tau0


class NullSpaceController(Controller):
    """A controller plus the null-space term (``mode`` ``damp`` or ``heading``).

    Parameters
    ----------
    base : Controller
        The task-space law (robust or model-based); its torque is unchanged, the term is added.
    mode : {"damp", "heading"}
    gains : NullSpaceGains, optional
    """

    gains_type = None

    def __init__(self, base: Controller, mode: str = "damp", gains: NullSpaceGains | None = None):
        if not isinstance(base, Controller) or isinstance(base, NullSpaceController):
            raise ConfigError(f"base: expected a casmm task-space Controller, got {type(base).__name__}")
        self.mode = check_mode("null_space", mode, tuple(m for m in NULL_SPACE_MODES if m != "off"))
        ns = NullSpaceGains() if gains is None else gains
        if not isinstance(ns, NullSpaceGains):
            raise ConfigError(f"null-space gains: expected NullSpaceGains, got {type(ns).__name__}")
        self.base = base
        self.name = base.name
        self.n_xc = base.n_xc
        super().__init__(_CombinedGains(base.gains, ns))

    @property
    def null_space_gains(self) -> NullSpaceGains:
        return self.gains.null_space

    def cache_key(self) -> tuple:
        return (type(self), self.base.cache_key(), self.mode)

    def gain_vector(self, gains=None):
        """``g`` = base gains then null-space gains; a base gains record alone keeps this term's gains."""
        if gains is not None and not isinstance(gains, _CombinedGains):
            gains = _CombinedGains(gains, self.null_space_gains)
        return super().gain_vector(gains)

    def law(self, s: ControlSignals) -> ControlOutput:
        n_base = self.base.n_g
        out = self.base.law(ControlSignals(**{**s.__dict__, "g": s.g[0:n_base]}))
        k_ns, k_psi, psi_d = s.g[n_base], s.g[n_base + 1], s.g[n_base + 2]
        tau_ns = null_space_torque(self.mode, s.q, s.nu, s.p, s.model, k_ns, k_psi, psi_d)
        return ControlOutput(tau=out.tau + tau_ns, xc_dot=out.xc_dot, signals={**out.signals, "tau_ns": tau_ns})

    def describe(self) -> str:
        return f"{self.base.describe()} + null-space {self.mode} ({self.null_space_gains})"


def with_null_space(controller: Controller, mode: str = "off", gains: NullSpaceGains | None = None) -> Controller:
    """``controller`` with the null-space term of ``mode``; ``off`` returns it unchanged (the paper's law)."""
    mode = check_mode("null_space", mode, NULL_SPACE_MODES)
    if mode == "off":
        return controller
    return NullSpaceController(controller, mode, gains)
