"""Monte-Carlo sweeps: a spec of distributions, a resumable Parquet store, local/process/Dask executors,
a report, and the replay of any sample (docs/sweep.md).

* :mod:`~casmm.sweep.spec` — :class:`SweepSpec` (TOML/JSON, presets), deterministic :meth:`SweepSpec.sample`;
  :mod:`~casmm.sweep.dist` — its distributions; :mod:`~casmm.sweep.design` — a spec's design (the
  user's robot, scenario, sensor and limits; docs/sweep.md "A sweep of your robot");
* :mod:`~casmm.sweep.run` — the evaluation of a chunk of samples (one BatchSimulator call per structure);
* :mod:`~casmm.sweep.store` — append-only Parquet parts keyed by code, spec and sample index;
* :mod:`~casmm.sweep.executors` — :func:`run_sweep` on a local, process-pool, Dask or any executor;
* :mod:`~casmm.sweep.report` — figures and the markdown report;
* :func:`replay` — one sample rerun exactly, with its trajectories.

The layer sits above the loop (it runs :class:`~casmm.loop.batch.BatchSimulator` and
:class:`~casmm.loop.SampledLoop`) and below report/commands.
"""

from casmm.sweep.executors import EXECUTORS, SweepSummary, run_sweep
from casmm.sweep.replay import load_sweep, replay
from casmm.sweep.spec import (
           PRESETS,
           Dist,
           Sample,
           SweepSpec,
           load_spec,
           preset,
           spec_from_dict,
)
from casmm.sweep.store import SweepStore, read_table

__all__ = ["SweepSpec", "Sample", "Dist", "load_spec", "preset", "spec_from_dict", "PRESETS", "run_sweep",
           "SweepSummary", "EXECUTORS", "SweepStore", "read_table", "replay", "load_sweep"]
