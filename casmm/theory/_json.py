"""JSON-able copies of the theory layer's results (numpy scalars and arrays, non-finite floats).

Every report of :mod:`casmm.theory` (bound curves, certificates, ``verify``, tuning results) goes
through :func:`jsonable`, so that ``json.dumps`` accepts it: ``inf`` becomes the string ``"inf"``,
NaN becomes ``None``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["jsonable"]


def jsonable(x):
    """``x`` with dicts, lists, arrays and numpy scalars turned into JSON types (recursively).

    Parameters
    ----------
    x : object
        A dict, list, tuple, ndarray, numpy scalar, float or anything ``json`` takes as is.

    Returns
    -------
    object
        The same structure with string keys, lists for arrays and tuples, Python scalars, and
        ``"inf"`` / ``"-inf"`` / ``None`` for the non-finite floats.
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else (None if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x
