"""Input checks shared by every public entry point.

Every check raises early with a message that names the field and the
expected form, so a user never gets a CasADi or numpy traceback from deep
inside an expression for a mistyped argument.
"""

from __future__ import annotations

import numbers

import numpy as np

from casmm.errors import ConfigError

__all__ = ["as_number", "as_vector", "as_matrix", "as_positive_diagonal", "require_finite", "reject_booleans"]


def reject_booleans(name: str, value) -> None:
    """Raise ``ConfigError`` if ``value`` is or holds a boolean or a string: neither is a number here.

    JSON ``[true, true, true]``, ``RobotParams(m_p=True)`` or a gains file's ``"1.5"`` would
    otherwise be read as numbers by ``float``/``np.asarray`` (a silently accepted wrong input).
    """
    if isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"{name}: expected a number, got the boolean {value!r}")
    if isinstance(value, (str, bytes)):
        raise ConfigError(f"{name}: expected a number, got the string {value!r}")
    if value is None:
        raise ConfigError(f"{name}: expected a number, got None (JSON null)")
    if isinstance(value, np.ndarray):
        if value.dtype == bool or value.dtype.kind in "USO" and any(isinstance(v, (str, bytes, bool))
                                                                    for v in value.ravel()):
            raise ConfigError(f"{name}: expected numbers, got {value.dtype} entries")
        return
    if isinstance(value, (list, tuple)):
        for v in value:
            reject_booleans(name, v)


def as_number(name: str, value, *, positive: bool = False, nonnegative: bool = False) -> float:
    """Return ``value`` as a finite float, or raise ``ConfigError`` naming ``name``.

    Booleans, strings, None and NaN/inf are refused; ``positive``/``nonnegative`` add the sign.
    """
    reject_booleans(name, value)
    if not isinstance(value, numbers.Real):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise ConfigError(f"{name}: expected a finite number, got an integer beyond the float range") from None
    if not np.isfinite(v):
        raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    if positive and not v > 0:
        raise ConfigError(f"{name}: must be > 0, got {value!r}")
    if nonnegative and not v >= 0:
        raise ConfigError(f"{name}: must be >= 0, got {value!r}")
    return v


def require_finite(name: str, value: np.ndarray) -> np.ndarray:
    """Raise ``ValueError`` naming ``name`` if ``value`` holds NaN or inf."""
    if not np.all(np.isfinite(value)):
        bad = np.flatnonzero(~np.isfinite(np.ravel(value)))
        raise ConfigError(
            f"{name}: expected finite numbers, got NaN/inf at flat index {bad.tolist()}"
        )
    return value


def as_vector(name: str, value, size: int) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size``.

    Accepts lists, tuples, 1-D arrays and column/row arrays of the right
    length; anything else raises ``ValueError`` naming ``name``.
    """
    reject_booleans(name, value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{name}: expected {size} numbers, got {value!r}") from exc
    if arr.size != size or (arr.ndim > 1 and max(arr.shape) != arr.size):
        raise ConfigError(f"{name}: expected shape ({size},), got shape {arr.shape}")
    return require_finite(name, arr.reshape(size))


def as_matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    """Return ``value`` as a finite float matrix of exactly ``shape``."""
    reject_booleans(name, value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{name}: expected a {shape[0]}x{shape[1]} matrix of numbers, got {value!r}") from exc
    if arr.shape != shape:
        raise ConfigError(f"{name}: expected shape {shape}, got shape {arr.shape}")
    return require_finite(name, arr)


def as_positive_diagonal(name: str, value, size: int) -> tuple[float, ...]:
    """Return the diagonal of a positive-definite diagonal gain as a tuple.

    Accepts a scalar (broadcast), a length-``size`` sequence, or a
    ``size x size`` matrix that must be diagonal. Gains in the paper are
    "adjustable positive definite diagonal" (APDD) matrices, so anything
    off-diagonal or non-positive is rejected rather than silently projected.
    """
    reject_booleans(name, value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ConfigError(f"{name}: expected a scalar, {size} diagonal entries or a {size}x{size} diagonal "
                          f"matrix of numbers, got {value!r}") from exc
    if arr.ndim == 0:
        diag = np.full(size, float(arr))
    elif arr.ndim == 1:
        if arr.size != size:
            raise ConfigError(
                f"{name}: expected a scalar, {size} diagonal entries or a "
                f"{size}x{size} diagonal matrix, got shape {arr.shape}"
            )
        diag = arr
    elif arr.ndim == 2:
        if arr.shape != (size, size):
            raise ConfigError(
                f"{name}: expected a {size}x{size} diagonal matrix, got shape {arr.shape}"
            )
        off = arr - np.diag(np.diag(arr))
        if np.any(off != 0.0):
            raise ConfigError(f"{name}: must be diagonal (APDD gain), got off-diagonal entries")
        diag = np.diag(arr)
    else:
        raise ConfigError(f"{name}: expected scalar, vector or matrix, got ndim={arr.ndim}")
    require_finite(name, diag)
    if np.any(diag <= 0.0):
        raise ConfigError(f"{name}: diagonal entries must be > 0 (positive definite), got {diag.tolist()}")
    return tuple(float(v) for v in diag)
