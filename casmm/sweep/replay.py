"""Rerun one sample of a finished (or partial) sweep from its folder: :func:`replay`."""

from __future__ import annotations

import numpy as np

from casmm.errors import ConfigError
from casmm.loop import SimResult
from casmm.sweep.run import Evaluator
from casmm.sweep.spec import spec_from_dict
from casmm.sweep.store import read_spec_json, read_table, same_value

__all__ = ["load_sweep", "replay", "replay_report", "sample_id"]


def sample_id(sweep_id, n: int) -> int:
    """The sample index of ``sweep_id``: an index (int or decimal text) in ``[0, n)``.

    Raises
    ------
    ConfigError
        Anything else.
    """
    if isinstance(sweep_id, str) and sweep_id.strip().isdigit():
        sweep_id = int(sweep_id.strip())
    if isinstance(sweep_id, bool) or not isinstance(sweep_id, (int, np.integer)) or not 0 <= sweep_id < n:
        raise ConfigError(f"sample id: expected a sample index in [0, {n}), got {sweep_id!r}")
    return int(sweep_id)


def load_sweep(folder):
    """``(Evaluator, spec.json record)`` of the sweep folder ``folder`` (the spec and base gains it ran with)."""
    doc = read_spec_json(folder)
    spec = spec_from_dict(doc["spec"], f"{folder}/spec.json")
    return Evaluator(spec, doc["gains"], threads=1), doc


def replay(folder, sweep_id) -> SimResult:
    """Sample ``sweep_id`` of the sweep in ``folder`` rerun exactly, with its full trajectories.

    The sample is regenerated from the recorded spec and ``(seed, index)``
    (:meth:`SweepSpec.sample`) and run through the same loop as in the sweep.
    ``provenance["sweep"]`` holds the index, the drawn values, and ``metrics`` / ``diverged_at``
    as the sweep computes them — equal, bit for bit, to the store's row for the same code
    (``provenance["sweep"]["row"]`` is that row, when the store holds it).
    :meth:`SimResult.metrics` recomputes the metrics from the trajectories
    (:func:`casmm.loop.compute_metrics`), equal to the in-Function ones to round-off.

    Raises
    ------
    ConfigError
        Not a sweep folder, or ``sweep_id`` not a sample index of it.
    """
    ev, doc = load_sweep(folder)
    index = sample_id(sweep_id, ev.spec.n)
    res = ev.replay(index)
    table, _ = read_table(folder, doc.get("key"))
    if table is not None:
        idx = table.column("index").to_numpy()
        hit = np.flatnonzero(idx == index)
        if hit.size:
            res.provenance["sweep"]["row"] = {c: table.column(c)[int(hit[0])].as_py() for c in table.column_names}
    return res


def replay_report(res: SimResult) -> dict:
    """What ``casmm simulate --replay`` prints: the sample, the sweep's metrics, and whether they equal the
    store's row bit for bit (``matches_store``: None when the store has no row for it)."""
    sw = res.provenance["sweep"]
    row = sw.get("row")
    match = None
    if row is not None:
        match = all(same_value(row[k], v) for k, v in sw["metrics"].items()) \
            and same_value(row["diverged_at"], sw["diverged_at"])
    return {"name": sw["name"], "index": sw["index"], "seed": sw["seed"], "structure": sw["structure"],
            "values": sw["values"], "diverged_at": sw["diverged_at"], "metrics": sw["metrics"],
            "matches_store": match}
