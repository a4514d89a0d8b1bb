"""Running a sweep: pending chunks -> an executor -> one Parquet part per finished chunk.

:func:`run_sweep` opens the store (:class:`~casmm.sweep.store.SweepStore`), computes the indices
no part holds, cuts them into chunks of ``spec.chunk`` and hands each chunk to an executor as
one call of :func:`casmm.sweep.run.run_chunk` (one BatchSimulator call per chunk and structure).
The driver alone writes the store, as each chunk comes back, so workers need no access to it.

Executors (``executor=``):

``"local"`` (default)
    Chunks run in this process, one after the other; the batch Function maps each chunk's runs
    over ``workers`` threads (``Function.map(N, "thread", workers)``).
``"process"``
    A :class:`concurrent.futures.ProcessPoolExecutor` with ``workers`` processes (``spawn``: a
    fresh interpreter per worker, no fork of CasADi's threads), one thread each.
``"dask"``
    ``distributed.Client(address)`` of a running scheduler, or (``address=None``) a
    ``LocalCluster`` with ``workers`` single-threaded worker processes.
a :class:`distributed.Client`
    A client the caller made (and closes), e.g. on an existing cluster.
a :class:`concurrent.futures.Executor`
    Any executor with ``submit`` (threads, processes, an MPI pool, ``Client.get_executor()``).

Compiled libraries reach workers through the disk cache (:mod:`casmm.compiled`,
``$CASMM_CACHE_DIR``): each worker process compiles the per-run Function of a structure on first
use or loads it from the cache (keyed by the C source, so a shared cache folder serves every
host of the same platform; a worker without it compiles once). docs/sweep.md gives the commands.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from casmm.errors import ConfigError
from casmm.store import Progress
from casmm.sweep.run import payload_of, run_chunk
from casmm.sweep.spec import SweepSpec
from casmm.sweep.store import SweepStore, code_digest

__all__ = ["EXECUTORS", "SweepSummary", "default_workers", "run_sweep"]

#: Executor names of :func:`run_sweep` (and ``casmm sweep --executor``).
EXECUTORS = ("local", "process", "dask")


def default_workers() -> int:
    """The CPUs this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass
class SweepSummary:
    """What one :func:`run_sweep` call did.

    Attributes
    ----------
    out : Path
    n : int
        Samples of the spec.
    computed, reused : int
        Samples run by this call, and samples already in the store.
    chunks : int
        Chunks run by this call.
    wall_s : float
        Wall time of this call (s).
    executor : str
    workers : int
    info : dict
        :func:`casmm.sweep.store.read_table`'s counts after the run.
    """

    out: Path
    n: int
    computed: int
    reused: int
    chunks: int
    wall_s: float
    executor: str
    workers: int
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"out": str(self.out), "n": self.n, "computed": self.computed, "reused": self.reused,
                "chunks": self.chunks, "wall_s": self.wall_s, "executor": self.executor, "workers": self.workers,
                **{k: v for k, v in self.info.items()}}


def _chunks(pending: list, size: int) -> list:
    return [pending[i:i + size] for i in range(0, len(pending), size)]


def run_sweep(spec: SweepSpec, out, *, executor="local", address: str | None = None, workers: int | None = None,
              progress=None, fresh: bool = False, max_chunks: int | None = None) -> SweepSummary:
    """Run (or resume) the sweep ``spec`` into the store folder ``out``.

    Parameters
    ----------
    spec : SweepSpec
    out : str or Path
        The sweep folder (created).
    executor : {"local", "process", "dask"}, distributed.Client or concurrent.futures.Executor
        See the module docstring.
    address : str, optional
        Dask scheduler address (``tcp://host:8786``); ``executor="dask"`` only.
    workers : int, optional
        Threads (local), processes (process) or LocalCluster workers (dask); default the CPUs
        this process may use. Ignored for a given Executor and a Dask ``address``.
    progress : callable, optional
        Called with ``[n/N runs] ... (elapsed, ETA)`` lines (:class:`casmm.store.Progress`).
    fresh : bool
        Discard the store's parts first.
    max_chunks : int, optional
        Stop after this many chunks (the rest stays pending for a rerun); for tests and for
        spreading a long sweep over several sessions.

    Returns
    -------
    SweepSummary

    Raises
    ------
    ConfigError
        A bad executor name or worker count, an ``address`` without ``executor="dask"``, or a store
        that holds another sweep or is held by another run.
    """
    if isinstance(executor, str):
        if executor not in EXECUTORS:
            raise ConfigError(f"executor: expected one of {list(EXECUTORS)} or a concurrent.futures.Executor, "
                              f"got {executor!r}")
        name = executor
    elif type(executor).__module__.split(".")[0] == "distributed" and hasattr(executor, "scheduler_info"):
        name = "dask"  # a distributed.Client the caller made (and closes)
    elif isinstance(executor, cf.Executor) or hasattr(executor, "submit"):
        name = type(executor).__name__
    else:
        raise ConfigError(f"executor: expected one of {list(EXECUTORS)} or a concurrent.futures.Executor, "
                          f"got {type(executor).__name__}")
    if address is not None and executor != "dask":
        raise ConfigError("address: a scheduler address needs executor='dask'")
    if workers is None:
        workers = default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 4096:
        raise ConfigError(f"workers: expected an integer in [1, 4096], got {workers!r}")
    # the driver's code digest goes with every chunk: a worker running other casmm code refuses it
    payload = {**payload_of(spec), "code": code_digest(design=spec.design is not None)}
    t0 = time.perf_counter()
    with SweepStore(out, spec, payload, fresh=fresh) as store:
        done = store.done()
        pending = [i for i in range(spec.n) if i not in done]
        chunks = _chunks(pending, spec.chunk)
        if max_chunks is not None:
            chunks = chunks[:max_chunks]
        prog = Progress(sum(len(c) for c in chunks), progress, "runs")
        if done and progress is not None:
            prog.note(f"{len(done & set(range(spec.n)))} of {spec.n} samples already in {out}; resuming")
        if chunks:
            _dispatch(name, executor, address, workers, payload, chunks, store, prog)
        _, info = store.read()
    return SweepSummary(out=Path(out), n=spec.n, computed=prog.total, reused=len(done & set(range(spec.n))),
                        chunks=len(chunks), wall_s=time.perf_counter() - t0, executor=name, workers=workers,
                        info=info)


def _label(idx) -> str:
    return f"samples {idx[0]}..{idx[-1]}"


def _dispatch(name, executor, address, workers, payload, chunks, store, prog) -> None:
    if name == "local":
        for idx in chunks:
            store.write_part(run_chunk(payload, idx, workers))
            prog.step(_label(idx), len(idx))
        return
    if name == "process":
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
            _drain(ex, payload, chunks, store, prog, threads=1)
        return
    if name == "dask":
        _dask(address, workers, payload, chunks, store, prog, None if isinstance(executor, str) else executor)
        return
    _drain(executor, payload, chunks, store, prog, threads=1)


def _drain(ex, payload, chunks, store, prog, threads) -> None:
    """Submit every chunk to ``ex``; write each part as its chunk finishes (any order)."""
    futures = {ex.submit(run_chunk, payload, idx, threads): idx for idx in chunks}
    try:
        for fut in cf.as_completed(futures):
            idx = futures[fut]
            store.write_part(fut.result())
            prog.step(_label(idx), len(idx))
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise


def _dask(address, workers, payload, chunks, store, prog, client=None) -> None:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        from casmm.errors import MissingDependencyError

        raise MissingDependencyError(f"executor 'dask' needs dask.distributed ({exc})") from None
    cluster = None
    own = client is None
    try:
        if own and address is None:
            # one thread per worker: a chunk's batch Function is single-threaded in a worker, the
            # parallelism is across workers (processes: no GIL or CasADi state shared)
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        elif own:
            client = Client(address)
        try:
            prog.note(f"dask: {len(client.scheduler_info().get('workers', {}))} workers at "
                      f"{client.scheduler.address}")
            # pure=False: a fresh task key per chunk, never a result cached by a long-lived scheduler
            futures = [client.submit(run_chunk, payload, idx, 1, pure=False) for idx in chunks]
            where = {f.key: idx for f, idx in zip(futures, chunks)}
            for fut in as_completed(futures):
                idx = where[fut.key]
                store.write_part(fut.result())
                prog.step(_label(idx), len(idx))
                fut.release()
        finally:
            if own:
                client.close()
    finally:
        if cluster is not None:
            cluster.close()
