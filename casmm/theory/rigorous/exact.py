"""Exact rational matrix checks: LDL^T positive definiteness and rigorous eigenvalue bounds.

A symmetric rational matrix is positive definite iff Gaussian elimination without pivoting
(LDL^T) produces only positive pivots; in exact rationals (python-flint ``fmpq``) that test
has no round-off, so it *proves* ``A > 0`` or exhibits the failing pivot. Floats convert to
rationals exactly (:func:`to_fmpq`). Used for ``P > 0``, ``P >= I`` and the decrease LMI of
the SDP certificate (after rounding the solver's ``P`` to rationals) and for rigorous
eigenvalue bounds of ball matrices (:func:`eig_bounds`: Weyl's inequality around an exactly
checked midpoint bound).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from flint import fmpq, fmpq_mat

from casmm.errors import ConfigError

__all__ = [
    "eig_bounds",
    "fmpq_from_str",
    "fmpq_to_str",
    "is_positive_definite",
    "ldl_pivots",
    "rational_matrix",
    "round_to_rational",
    "to_fmpq",
]


def to_fmpq(x) -> fmpq:
    """The exact rational value of a float (or int / Fraction / fmpq / 'p/q' string)."""
    if isinstance(x, fmpq):
        return x
    if isinstance(x, str):
        return fmpq_from_str(x)
    if isinstance(x, (int, np.integer)):
        return fmpq(int(x))
    if isinstance(x, Fraction):
        return fmpq(x.numerator, x.denominator)
    x = float(x)
    if not math.isfinite(x):
        raise ConfigError(f"to_fmpq: expected a finite number, got {x}")
    n, d = x.as_integer_ratio()
    return fmpq(n, d)


def fmpq_to_str(x: fmpq) -> str:
    """``"p/q"`` (or ``"p"``) of an exact rational, for JSON files."""
    return str(x)


def fmpq_from_str(s: str) -> fmpq:
    """The rational of ``"p/q"`` or ``"p"`` (ConfigError for anything else)."""
    try:
        f = Fraction(str(s).strip())
    except (ValueError, ZeroDivisionError) as e:
        raise ConfigError(f"expected an exact rational 'p/q', got {s!r}") from e
    return fmpq(f.numerator, f.denominator)


def round_to_rational(x: float, max_den: int = 2 ** 40) -> fmpq:
    """A short rational near ``x`` (``Fraction.limit_denominator``): the rounded solver output."""
    f = Fraction(float(x)).limit_denominator(max_den)
    return fmpq(f.numerator, f.denominator)


def rational_matrix(A) -> fmpq_mat:
    """An ``fmpq_mat`` from a 2-D array of floats / rationals / strings (exact)."""
    rows = [[to_fmpq(v) for v in row] for row in (A.tolist() if isinstance(A, fmpq_mat) else list(A))]
    if not rows or any(len(r) != len(rows[0]) for r in rows):
        raise ConfigError("rational_matrix: expected a non-empty rectangular matrix")
    return fmpq_mat(rows)


def ldl_pivots(A) -> list:
    """Pivots ``D`` of the exact ``A = L D L^T`` (no pivoting) of a symmetric rational matrix.

    Stops at the first pivot ``<= 0`` (that pivot is the last entry): then A is not positive definite.
    """
    M = rational_matrix(A)
    n = M.nrows()
    if M.ncols() != n:
        raise ConfigError("ldl_pivots: expected a square matrix")
    a = [[M[i, j] for j in range(n)] for i in range(n)]
    for i in range(n):
        for j in range(i):
            if a[i][j] != a[j][i]:
                raise ConfigError(f"ldl_pivots: matrix not symmetric at ({i}, {j})")
    piv = []
    for k in range(n):
        d = a[k][k]
        piv.append(d)
        if d <= 0:
            return piv
        for i in range(k + 1, n):
            f = a[i][k] / d
            if f != 0:
                for j in range(k + 1, i + 1):
                    a[i][j] -= f * a[j][k]
                    a[j][i] = a[i][j]
    return piv


def is_positive_definite(A) -> tuple[bool, dict]:
    """Exact test of ``A > 0`` by LDL^T; ``(ok, info)`` with the smallest pivot and its index."""
    piv = ldl_pivots(A)
    n = rational_matrix(A).nrows()
    k = min(range(len(piv)), key=lambda i: piv[i])
    ok = len(piv) == n and all(p > 0 for p in piv)
    return ok, {"min_pivot": _float(piv[k]), "min_pivot_index": int(k),
                "n_pivots": len(piv), "size": n}


def _float(x: fmpq) -> float:
    return float(Fraction(int(x.p), int(x.q)))


def eig_bounds(mid: np.ndarray, rad: np.ndarray) -> tuple[float, float]:
    """Rigorous ``(lo, hi)`` with ``lo <= lambda_min(A)``, ``lambda_max(A) <= hi`` for every symmetric
    ``A`` with ``|A - mid| <= rad`` entrywise.

    Weyl: ``lambda(A) in [lambda_min(mid) - ||R||_2, lambda_max(mid) + ||R||_2]`` with
    ``||R||_2 <= ||R||_F``. The midpoint bounds are float eigenvalues moved outward, then proved
    by exact LDL^T of ``mid - lo I`` and ``hi I - mid`` (moved further until the proof succeeds).
    """
    mid = 0.5 * (np.asarray(mid, float) + np.asarray(mid, float).T)
    rad = np.maximum(np.asarray(rad, float), np.asarray(rad, float).T)
    if not (np.all(np.isfinite(mid)) and np.all(np.isfinite(rad))):
        return -math.inf, math.inf
    n = mid.shape[0]
    ev = np.linalg.eigvalsh(mid)
    scale = max(1.0, float(np.abs(mid).max()))
    Mq = rational_matrix(mid)
    Iq = fmpq_mat(n, n, [fmpq(int(i == j)) for i in range(n) for j in range(n)])
    out = []
    for sign, e in ((-1, ev[0]), (1, ev[-1])):
        step = 1e-12 * scale
        for _ in range(60):
            f = float(e + sign * step)
            mu = to_fmpq(f)
            A = (Mq - Iq * mu) if sign < 0 else (Iq * mu - Mq)
            if is_positive_definite(A)[0]:
                break
            step *= 4
        else:
            return -math.inf, math.inf
        out.append(f)                      # mu is exactly the float f
    # ||R||_F rounded up; float division of the two exact parts above is within 1 ulp: step out
    rf = float(np.sqrt(np.sum(rad ** 2))) * (1 + 1e-12)
    lo = float(np.nextafter(out[0] - rf, -np.inf))
    hi = float(np.nextafter(out[1] + rf, np.inf))
    return float(np.nextafter(lo, -np.inf)), float(np.nextafter(hi, np.inf))
