"""External disturbance and parametric uncertainty of Section 4.

Remark 1 splits the additive disturbance of eq. (1),
``M q'' + C q' + N + d(t) = B tau + f``, into

    d(t) = d_ext(t) + d_Δunc(t).

* ``d_ext(t)`` is printed in Section 4 (entries in the q order
  ``x, y, θ, θ1, θ2``).
* ``d_Δunc(t)`` comes from the time-varying "true" parameters
  ``m_1 + 0.10 m_1 sin 3t``, ``m_2 + 0.10 m_2 sin 2t``, ``m_p + 0.05 m_p sin t``,
  ``f_{1,2} + 0.01 sin 3t``: the plant runs with :meth:`Disturbance.true_params`
  while the controller knows the nominal ones, and
  :func:`uncertainty_disturbance` expresses the difference as the additive
  term ``[M(p_true) - M(p_nom)] q'' + [C(p_true) - C(p_nom)] q' + [N(p_true) - N(p_nom)]``
  (a diagnostic; the simulator itself just uses ``p_true``).

:class:`Disturbance` scales the two parts independently (``ext_scale``,
``unc_scale``); how the paper's test conditions set them is explained in
:mod:`casmm.scenario.conditions` and docs/scenario.md. Only the listed
masses and frictions are perturbed: inertias, lengths and ``m_sensor`` keep
their nominal values, as the paper substitutes the perturbations "into the
m_p, m_1 and m_2 ... f_1 and f_2" only.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from casmm._validate import as_vector
from casmm.errors import ConfigError
from casmm.model import model_functions
from casmm.params import PARAM_NAMES
from casmm.scenario.trajectories import _as_time, _finite_real, _shown

__all__ = ["Disturbance", "true_plant", "uncertainty_disturbance", "D_EXT_AMPLITUDES", "PERTURBED_PARAMS",
           "DISTURBANCE_FREQUENCIES", "disturbance_signals"]

N_Q, N_P = 5, len(PARAM_NAMES)

#: Section 4's d_ext(t): (amplitude, angular frequency in rad/s) per entry of q = (x, y, θ, θ1, θ2).
D_EXT_AMPLITUDES: tuple[tuple[float, float], ...] = ((0.05, 3.0), (0.025, 3.0), (0.04, 3.0), (0.05, 3.0),
                                                     (0.1, 2.0))

#: Perturbed parameters: name -> (kind, amplitude, angular frequency). ``"relative"`` means
#: ``p (1 + s a sin(w t))``, ``"absolute"`` means ``p + s a sin(w t)``.
PERTURBED_PARAMS: dict[str, tuple[str, float, float]] = {
    "m_1": ("relative", 0.10, 3.0),
    "m_2": ("relative", 0.10, 2.0),
    "m_p": ("relative", 0.05, 1.0),
    "f_1": ("absolute", 0.01, 3.0),
    "f_2": ("absolute", 0.01, 3.0),
}

#: The angular frequencies (rad/s) of every ``sin(w t)`` the disturbance reads, in the order of
#: :func:`disturbance_signals`.
DISTURBANCE_FREQUENCIES: tuple[float, ...] = tuple(sorted({w for _, w in D_EXT_AMPLITUDES}
                                                          | {w for _, _, w in PERTURBED_PARAMS.values()}))


def disturbance_signals(t):
    """``sin(w t)`` for each of :data:`DISTURBANCE_FREQUENCIES`: the disturbance's time-only part.

    A loop that tabulates them once per horizon (they depend on time only) passes them back as
    ``signals`` to :func:`true_plant`; the expressions are the ones it would form itself
    (``sin(w * t)``), so the values are the same bit for bit.
    """
    return ca.vertcat(*[ca.sin(w * t) for w in DISTURBANCE_FREQUENCIES])


def _sine(t, w, signals):
    """``sin(w t)``: computed, or read from ``signals`` (:func:`disturbance_signals` at ``t``)."""
    return ca.sin(w * t) if signals is None else signals[DISTURBANCE_FREQUENCIES.index(w)]


def _as_param_vector(p_nom) -> ca.SX:
    """``p_nom`` as an SX column of length ``len(PARAM_NAMES)``."""
    if isinstance(p_nom, ca.SX):
        if p_nom.numel() != N_P or min(p_nom.shape) != 1:
            raise ConfigError(f"p_nom: expected {N_P} entries (casmm.params.PARAM_NAMES), got shape {p_nom.shape}")
        return ca.vec(p_nom)
    if isinstance(p_nom, ca.MX):
        raise ConfigError("p_nom: expected an SX, DM or numpy vector, got an MX")
    if isinstance(p_nom, ca.DM):
        p_nom = p_nom.full()
    return ca.SX(as_vector(f"p_nom (order casmm.params.PARAM_NAMES, {N_P} entries)", p_nom, N_P))


def _as_sx_vector(name: str, value, size: int) -> ca.SX:
    if isinstance(value, ca.SX):
        if value.numel() != size or min(value.shape) != 1:
            raise ConfigError(f"{name}: expected {size} entries, got shape {value.shape}")
        return ca.vec(value)
    if isinstance(value, ca.DM):
        value = value.full()
    return ca.SX(as_vector(name, value, size))


@dataclass(frozen=True)
class Disturbance:
    """Scaled Section 4 disturbance: external part and parametric perturbation.

    Parameters
    ----------
    ext_scale : float
        Multiplies ``d_ext(t)``; 1.0 is the amplitude printed in Section 4.
    unc_scale : float
        Multiplies the amplitudes of the parametric perturbations
        (:data:`PERTURBED_PARAMS`); since ``d_Δunc`` is linear in them, it
        scales ``d_Δunc`` by the same factor. Above 10 the perturbed ``m_1``,
        ``m_2`` (relative amplitude 0.10) and, for the paper's ``f = 0.1``,
        ``f_1``, ``f_2`` can become negative, above 20 ``m_p``; the paper's
        largest condition uses 8 (masses ``m (1 ± 0.8)``, ``f = 0.1 ± 0.08``).

    Examples
    --------
    >>> import casadi as ca
    >>> t = ca.SX.sym("t")
    >>> Disturbance(0.5, 0.5).d_ext(t).shape
    (5, 1)
    """

    ext_scale: float = 1.0
    unc_scale: float = 1.0

    def __post_init__(self):
        for name in ("ext_scale", "unc_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not _finite_real(v):
                raise ConfigError(f"Disturbance.{name}: expected a finite number, got {_shown(v)}")
            if v < 0:
                raise ConfigError(f"Disturbance.{name}: must be >= 0, got {v}")
            object.__setattr__(self, name, float(v))

    @classmethod
    def none(cls) -> "Disturbance":
        """No external disturbance and nominal parameters (``Disturbance(0, 0)``)."""
        return cls(0.0, 0.0)

    @property
    def is_zero(self) -> bool:
        """True when both scales are zero (plant = nominal model, ``d = 0``)."""
        return self.ext_scale == 0.0 and self.unc_scale == 0.0

    def d_ext(self, t, signals=None) -> ca.SX:
        """External disturbance ``ext_scale * d_ext(t)`` of Section 4, SX (5,), q order ``x, y, θ, θ1, θ2``.

        It is the ``d(t)`` of eq. (1) (left-hand side, so it opposes ``B tau``)
        before the nonholonomic projection ``d_j = S^T d`` of eq. (6). ``signals``: the
        :func:`disturbance_signals` at ``t`` if tabulated (else computed here).
        """
        t = _as_time(t) if signals is None else t
        return ca.vertcat(*[self.ext_scale * (a * _sine(t, w, signals)) for a, w in D_EXT_AMPLITUDES])

    def true_params(self, t, p_nom, signals=None) -> ca.SX:
        """Time-varying "true" plant parameters, SX (``len(PARAM_NAMES)``,).

        Parameters
        ----------
        t : casadi.SX or float
            Scalar time.
        p_nom : casadi.SX, casadi.DM or array_like
            Nominal parameter vector in :data:`casmm.params.PARAM_NAMES` order
            (e.g. ``RobotParams.paper().vector()``).
        signals : casadi.SX, optional
            :func:`disturbance_signals` at ``t`` if tabulated (else computed here).

        Returns
        -------
        casadi.SX
            ``p_nom`` with ``m_1 (1 + 0.10 s sin 3t)``, ``m_2 (1 + 0.10 s sin 2t)``,
            ``m_p (1 + 0.05 s sin t)``, ``f_1 + 0.01 s sin 3t``,
            ``f_2 + 0.01 s sin 3t`` (``s = unc_scale``); every other entry unchanged.
        """
        t = _as_time(t) if signals is None else t
        p = _as_param_vector(p_nom)
        s = self.unc_scale
        entries = [p[i] for i in range(N_P)]
        for name, (kind, amp, w) in PERTURBED_PARAMS.items():
            i = PARAM_NAMES.index(name)
            delta = s * amp * _sine(t, w, signals)
            entries[i] = p[i] * (1 + delta) if kind == "relative" else p[i] + delta
        return ca.vertcat(*entries)


def uncertainty_disturbance(t, q, qd, qdd, p_nom, disturbance: Disturbance) -> ca.SX:
    """``d_Δunc`` of Remark 1: the parametric perturbation written as an additive term of eq. (1).

    Parameters
    ----------
    t : casadi.SX or float
        Scalar time.
    q, qd, qdd : casadi.SX or array_like
        Coordinates, velocity and acceleration (5 each, q order).
    p_nom : casadi.SX, casadi.DM or array_like
        Nominal parameters (:data:`casmm.params.PARAM_NAMES` order).
    disturbance : Disturbance
        Supplies ``unc_scale`` (``ext_scale`` is not used here).

    Returns
    -------
    casadi.SX
        ``[M(p_t) - M(p_n)] qdd + [C(p_t) - C(p_n)] qd + [N(p_t) - N(p_n)]`` (5,),
        with ``p_t = disturbance.true_params(t, p_nom)``. A plant with
        ``p_t`` obeys eq. (1) of the nominal model with ``d = d_Δunc``
        (plus ``d_ext``). Evaluated from :func:`casmm.model.model_functions`.
    """
    if not isinstance(disturbance, Disturbance):
        raise ConfigError(f"disturbance: expected a Disturbance, got {disturbance!r}")
    t = _as_time(t)
    q = _as_sx_vector("q", q, N_Q)
    qd = _as_sx_vector("qd", qd, N_Q)
    qdd = _as_sx_vector("qdd", qdd, N_Q)
    p_n = _as_param_vector(p_nom)
    p_t = disturbance.true_params(t, p_n)
    fn = model_functions()
    dM = fn.M(q, p_t) - fn.M(q, p_n)
    dC = fn.C(q, qd, p_t) - fn.C(q, qd, p_n)
    dN = fn.N(q, qd, p_t) - fn.N(q, qd, p_n)
    return dM @ qdd + dC @ qd + dN


def true_plant(t, p, scales, signals=None):
    """The plant the loop controls at ``t``: ``(p_true, d)`` of Section 4 with runtime scales.

    The one home of the "true plant" expressions used by every closed loop (continuous, sampled)
    and by the bound checker, so that ``scales = (ext_scale, unc_scale)`` can be a runtime input
    and one Function serves both test conditions::

        p_true = p + unc_scale (true_params_1(t, p) - p),    d = ext_scale d_ext_1(t)

    where ``true_params_1``, ``d_ext_1`` are :class:`Disturbance` ``(1, 1)``: the perturbation is
    affine in the scale, so this equals ``Disturbance(ext, unc)`` in exact arithmetic (the
    reading of "0.5 and 8 times more disturbance": docs/scenario.md).

    Parameters
    ----------
    t : casadi.SX or casadi.MX or float
        Scalar time.
    p : casadi.SX or casadi.DM
        Base (nominal) parameter vector, :data:`casmm.params.PARAM_NAMES` order.
    scales : casadi.SX or array_like
        ``(ext_scale, unc_scale)``.
    signals : casadi.SX, optional
        :func:`disturbance_signals` at ``t``, when the caller tabulated them (the continuous
        loop's step reads them from its reference table); default: computed from ``t``.

    Returns
    -------
    tuple
        ``(p_true, d)``: the true parameters and the additive disturbance of eq. (1).
    """
    base = Disturbance(1.0, 1.0)
    p_true = p + scales[1] * (base.true_params(t, p, signals) - p)
    d = scales[0] * base.d_ext(t, signals)
    return p_true, d
