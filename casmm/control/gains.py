"""Gain records, the gain-vector layout and the one gains-file loader.

A controller's gains reach its CasADi law as one runtime vector ``g``, so one Function (and one
compiled library) serves every gain set. :data:`GAIN_LAYOUT` is the only place that orders the
entries of ``g``; :func:`split_gains` cuts ``g`` (numeric or symbolic) along it, and
:func:`gain_vector` builds it from a record. :func:`load_gains` is the only reader of gains files
(``casmm simulate|engine|export|verify|tune --gains``, the studies and :meth:`Gains.from_file`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from casmm._validate import as_positive_diagonal
from casmm.errors import ConfigError

__all__ = ["Gains", "ModelBasedGains", "GAIN_LAYOUT", "GAIN_TYPES", "gain_vector", "split_gains", "load_gains",
           "read_gains_file"]


@dataclass(frozen=True)
class Gains:
    """Gains of the robust controller, eqs. (16), (17), (22), (24).

    Each is an adjustable positive definite diagonal (APDD) matrix, stored as
    its diagonal: ``k``, ``alpha1``, ``alpha2`` in R^{c_t} (c_t = 3) and
    ``K_lambda`` in R^{c_h} (c_h = 1). Scalars broadcast; full matrices must
    be diagonal.
    """

    k: tuple[float, ...] = field(default=(48.6, 37.8, 468.0))
    alpha1: tuple[float, ...] = field(default=(0.036, 0.036, 3.0))
    alpha2: tuple[float, ...] = field(default=(28.0, 71.68, 0.0056))
    K_lambda: tuple[float, ...] = field(default=(12250.0,))

    C_T = 3
    C_H = 1

    def __post_init__(self):
        for name, size in GAIN_LAYOUT["robust"]:
            object.__setattr__(self, name, as_positive_diagonal(f"Gains.{name}", getattr(self, name), size))

    @classmethod
    def paper(cls) -> "Gains":
        """Table 5 gains."""
        return cls()

    def to_dict(self) -> dict:
        return {name: list(getattr(self, name)) for name, _ in GAIN_LAYOUT["robust"]}

    @classmethod
    def from_dict(cls, data: dict, source: str = "gains") -> "Gains":
        """Build from a mapping with exactly the keys of :meth:`to_dict`."""
        return cls(**_checked_keys(data, "robust", source))

    @classmethod
    def from_file(cls, path) -> "Gains":
        """Read a JSON gains file (as written by :meth:`to_file`); see :func:`load_gains`."""
        return read_gains_file(path, "robust")[0]

    def to_file(self, path, **provenance) -> None:
        """Write ``{"gains": ..., **provenance}`` as JSON."""
        Path(path).write_text(json.dumps({"gains": self.to_dict(), **provenance}, indent=2))


@dataclass(frozen=True)
class ModelBasedGains:
    """Gains of the computed-torque comparison law (diagonals).

    The default places every task axis at a critically damped pair with
    ``omega_n = 10 rad/s`` (``K_p = omega_n^2``, ``K_v = 2 omega_n``) and uses a
    unit force-feedback gain ``K_f = 1``: textbook values, not tuned against
    the robust controller (docs/control.md).
    """

    K_p: tuple = (100.0, 100.0, 100.0)
    K_v: tuple = (20.0, 20.0, 20.0)
    K_f: tuple = (1.0,)

    def __post_init__(self):
        for name, size in GAIN_LAYOUT["model-based"]:
            object.__setattr__(self, name, as_positive_diagonal(f"ModelBasedGains.{name}", getattr(self, name), size))

    @classmethod
    def default(cls) -> "ModelBasedGains":
        return cls()

    def to_dict(self) -> dict:
        return {name: list(getattr(self, name)) for name, _ in GAIN_LAYOUT["model-based"]}

    @classmethod
    def from_dict(cls, data: dict, source: str = "gains") -> "ModelBasedGains":
        return cls(**_checked_keys(data, "model-based", source))


#: Entries of the runtime gain vector ``g`` of each controller, in order: (name, size).
GAIN_LAYOUT = {"robust": (("k", 3), ("alpha1", 3), ("alpha2", 3), ("K_lambda", 1)),
               "model-based": (("K_p", 3), ("K_v", 3), ("K_f", 1))}

#: The gains record of each controller.
GAIN_TYPES = {"robust": Gains, "model-based": ModelBasedGains}


def _controller_name(controller: str) -> str:
    if controller not in GAIN_LAYOUT:
        raise ConfigError(f"controller: expected one of {sorted(GAIN_LAYOUT)}, got {controller!r}")
    return controller


def _checked_keys(data, controller: str, source: str) -> dict:
    expected = [name for name, _ in GAIN_LAYOUT[_controller_name(controller)]]
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a JSON object with keys {', '.join(expected)}")
    unknown, missing = set(data) - set(expected), set(expected) - set(data)
    if unknown or missing:
        raise ConfigError(f"{source}: expected keys {sorted(expected)} for the {controller} controller; "
                          f"missing {sorted(missing)}, unknown {sorted(unknown)}")
    return {k: data[k] for k in expected}


def gain_vector(gains) -> np.ndarray:
    """The runtime vector ``g`` of a gains record, in :data:`GAIN_LAYOUT` order."""
    return np.concatenate([np.asarray(v, dtype=float) for v in gains.to_dict().values()])


def split_gains(g, controller: str = "robust") -> dict:
    """``{name: slice of g}`` along :data:`GAIN_LAYOUT` (numpy arrays or CasADi symbols alike)."""
    out, off = {}, 0
    for name, size in GAIN_LAYOUT[_controller_name(controller)]:
        out[name] = g[off:off + size]
        off += size
    return out


def read_gains_file(path, controller: str = "robust"):
    """Read a JSON gains file for ``controller``: ``(gains record, provenance dict)``.

    The file is ``{"gains": {...}, ...provenance}`` (as written by :meth:`Gains.to_file` or
    ``casmm tune``) or the bare gains mapping. A ``"controller"`` key, if present, must match.

    Raises
    ------
    ConfigError
        Missing, unreadable or malformed file, or gains for another controller (one line that
        names the file).
    """
    cls = GAIN_TYPES[_controller_name(controller)]
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"gains file {p}: not found") from None
    except IsADirectoryError:
        raise ConfigError(f"gains file {p}: is a folder, expected a JSON file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"gains file {p}: not valid JSON ({exc})") from None
    except OSError as exc:
        raise ConfigError(f"gains file {p}: cannot be read ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"gains file {p}: expected a JSON object")
    if "controller" in data and data["controller"] != controller:
        raise ConfigError(f"gains file {p}: written for controller {data['controller']!r}, not {controller!r}")
    nested = isinstance(data.get("gains"), dict)
    raw = data["gains"] if nested else data
    raw = {k: v for k, v in raw.items() if k != "controller"}
    provenance = {k: v for k, v in data.items() if k != "gains"} if nested else {}
    return cls.from_dict(raw, source=f"gains file {p}"), provenance


def load_gains(spec, controller: str = "robust"):
    """Gains from ``spec``: ``"paper"`` (Table 5, robust only) or a gains file (:func:`read_gains_file`).

    Returns the gains record only; :func:`read_gains_file` also gives the file's provenance.
    """
    if isinstance(spec, str) and spec == "paper":
        if _controller_name(controller) != "robust":
            raise ConfigError("gains: 'paper' (Table 5) exists for the robust controller only")
        return Gains.paper()
    return read_gains_file(spec, controller)[0]
