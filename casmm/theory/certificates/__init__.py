"""Certificates of ultimate boundedness for the robust controller, from the paper's to less conservative ones.

:data:`CERTIFICATES` is the registry: name -> a :class:`~casmm.theory.certificates.base.CertificateMethod`
with one ``certify(inputs) -> Certificate``, in the order the CLI and ``gain_study.csv`` use:

``analytic``
    (29) and (38) as printed (:mod:`~casmm.theory.certificates.analytic`).
``sdp``
    the paper's structure ``V = 1/2 xi' P xi + 1/2 r' M_ST r`` with a free ``P >= I``
    (:mod:`~casmm.theory.certificates.sdp`); never worse than ``analytic``.
``linear-exact``
    a funnel with the exact linear part ``A(t, q)`` of the z-dynamics on an LTV grid
    (:mod:`~casmm.theory.certificates.funnel`).

What none of them covers: the contact phase. In contact the force loop cancels the
``-k_3 r_3^2`` term exactly and the constrained error channel is frozen (docs/theory.md, "The
term the paper drops"), so all three certify the free-motion dynamics (the paper's (18) with
``lambda = 0``, where (33) holds exactly) over the whole time axis, and say so in
``covers_contact``. Grid-based and sampled constants make them *sampled* certificates (the
``method`` field), not proofs.
"""

from __future__ import annotations

import numpy as np

from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.scenario import Scenario
from casmm.theory.bounds import BoundCurves
from casmm.theory.certificates.analytic import ANALYTIC, certificate_analytic
from casmm.theory.certificates.base import LMI_TOL, Certificate, CertificateInputs, CertificateMethod
from casmm.theory.certificates.check import check_decrease
from casmm.theory.certificates.funnel import (LINEAR_EXACT, certificate_linear_exact, equilibrium_shift, ltv_family,
                                              reference_jumps)
from casmm.theory.certificates.sdp import SDP, certificate_sdp, sdp_decrease_lmi
from casmm.theory.region import ConfigurationRegion

__all__ = ["CERTIFICATES", "Certificate", "CertificateInputs", "CertificateMethod", "certificate_method", "run_certificate",
           "decrease_check", "certificate_analytic", "certificate_sdp", "certificate_linear_exact",
           "sdp_decrease_lmi", "ltv_family", "reference_jumps", "equilibrium_shift", "LMI_TOL"]

#: The certificates by name (the CLI's ``--certificates`` and the study's columns, in this order).
CERTIFICATES: dict[str, CertificateMethod] = {m.name: m for m in (ANALYTIC, SDP, LINEAR_EXACT)}


def certificate_method(name: str) -> CertificateMethod:
    """The registered certificate ``name`` (:class:`~casmm.errors.ConfigError` for an unknown one)."""
    if name not in CERTIFICATES:
        raise ConfigError(f"certificate: expected one of {list(CERTIFICATES)}, got {name!r}")
    return CERTIFICATES[name]


def run_certificate(name: str, gains: Gains, scenario: Scenario, region: ConfigurationRegion, curves: BoundCurves,
                    z0: np.ndarray, V0: float, M0: np.ndarray, params=None, **kw) -> Certificate:
    """Run certificate ``name`` (one of :data:`CERTIFICATES`) with the method's options ``kw``.

    Parameters
    ----------
    name : str
    gains, scenario, region, curves, z0, V0, M0, params
        The fields of :class:`~casmm.theory.certificates.base.CertificateInputs`.

    Returns
    -------
    Certificate
    """
    method = certificate_method(name)
    inputs = CertificateInputs(gains=gains, curves=curves, z0=z0, V0=V0, M0=M0, scenario=scenario, region=region,
                               params=params)
    return method.certify(inputs, **kw)


def decrease_check(cert: Certificate, gains: Gains, system, n: int = 2000, seed: int = 0) -> dict:
    """Sampled check of the decrease condition a certificate claims on its domain.

    The claim ``V' <= -gamma V + const`` comes from the certificate's method ((38) for
    ``analytic``, the S-procedure's for ``sdp``; the funnel claims none and is refused);
    ``system`` is the sampler/dynamics pair of :func:`~casmm.theory.certificates.check.check_decrease`.
    """
    method = certificate_method(cert.name)
    if not method.claims_decrease:
        raise ConfigError(f"decrease_check: expected an analytic or sdp certificate, got {cert.name!r}")
    return check_decrease(cert, lambda: method.decrease_claim(cert, gains), system, n=n, seed=seed)
