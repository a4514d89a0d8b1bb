"""Batched closed-loop runs: N simulations of one structure in one call of one mapped Function.

A :class:`BatchSimulator` takes a :class:`~casmm.loop.continuous.ClosedLoop` (controller,
scenario, :class:`~casmm.loop.continuous.SimOptions`) and evaluates N runs that differ only in
runtime inputs — gains ``g``, the controller's nominal parameters ``p_ctrl``, the plant's base
parameters ``p_plant``, the disturbance scales and the closed-loop initial state ``x0`` — in one
call of one CasADi Function mapped over the runs with ``Function.map(N, "thread", threads)``.

One run is the Function ``casmm_run(x0, g, p_ctrl, p_plant, scales) -> (metrics, diverged_at)``:

* the runtime inputs are carried in the accumulator of a ``fold`` over the horizon, so each is
  one column per *run* (never repeated over the 12,000 steps);
* the step is the loop's own :attr:`ClosedLoop.step` (one source of truth: the same arithmetic
  as :meth:`ClosedLoop.run`, bit for bit, since ``t_k = k dt`` is formed the same way);
* the metrics are accumulated as running sums, maxima and first-onset values inside the fold,
  so nothing of size 12,000 is ever written (metrics-only output);
* the divergence test is :func:`casmm.loop.integrate.diverged_rows` written in-Function:
  a state entry that is not ``|x_i| <= DIVERGENCE_LIMIT`` (NaN, inf or exploding).

``casmm_run`` is compiled once per loop structure by :func:`casmm.compiled.compile_keyed`
(cached on disk under a cheap key; the library does not depend on N) and mapped in CasADi for
each N.

:data:`METRIC_KEYS` lists what :attr:`BatchResult.metrics` holds: the keys of
:func:`casmm.loop.metrics.compute_metrics` that a running accumulation can give. Not included:
``wall_s`` (per call, not per run: :attr:`BatchResult.wall_s`) and ``max_null_speed`` (needs
``J_jt^+`` per sample; run the index with ``keep`` and use ``compute_metrics``).
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from casmm import modes
from casmm.compiled import EXACT_FLAGS, function_key
from casmm.errors import ConfigError
from casmm.loop.continuous import ClosedLoop
from casmm.loop.inputs import pack_inputs
from casmm.loop.integrate import DIVERGENCE_LIMIT
from casmm.loop.signals import OUTPUTS
from casmm.params import PARAM_NAMES, RobotParams
from casmm.steplib import StepLibrary, compile_step_library

__all__ = ["BatchSimulator", "BatchResult", "METRIC_KEYS", "DEFAULT_FLAGS", "FAST_FLAGS", "batch_run_function", "run_parts", "legacy_batch_function"]

#: Metrics :class:`BatchResult` holds per run, named and defined as in
#: :func:`casmm.loop.metrics.compute_metrics` (equal to round-off).
METRIC_KEYS: tuple[str, ...] = (
    "rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR", "tv_tau1", "tv_tau2", "tec", "max_force_err",
    "max_nonholonomic", "max_theta_contact", "max_penetration_free", "onset_gap", "onset_normal_velocity",
    "contact_start", "n_contact_switches", "min_lambda_contact", "peak_tauL", "peak_tauR", "peak_tau1", "peak_tau2",
    "peak_tau", "heading_range")


#: Compiler flags of the per-run library (docs/simulation.md "Batched runs and speed"; CPU time
#: per 12 s run, robust controller, min of 10 interleaved calls: -O1 23.5 ms, these 20.5 ms):
#: :data:`casmm.compiled.EXACT_FLAGS`, the flags of ClosedLoop.run's compiled library too, so
#: every operation rounds as in the single runs and the metrics are theirs up to summation order
#: (tested).
DEFAULT_FLAGS: tuple[str, ...] = EXACT_FLAGS

#: ~7 % faster than :data:`DEFAULT_FLAGS` (19.0 ms per run): fused multiply-adds allowed, so the
#: metrics agree with single runs to round-off only (measured <= 5e-13 relative after 12,000
#: steps on the paper's conditions), and libraries built on CPUs with and without FMA differ.
FAST_FLAGS: tuple[str, ...] = ("-O3", "-march=native", "-fno-semantic-interposition")

# accumulator slots after [x, k, g, p_ctrl, p_plant, scales]: name -> (size, initial value)
_ACC = (("se_X", 3, 0.0), ("se_f", 1, 0.0), ("tv", 4, 0.0), ("tec", 1, 0.0), ("max_ef", 1, 0.0),
        ("max_nh", 1, 0.0), ("max_th", 1, 0.0), ("max_pen", 1, 0.0), ("onset_gap", 1, 0.0), ("onset_vn", 1, 0.0),
        ("cs", 1, np.inf), ("switches", 1, 0.0), ("min_lam", 1, np.inf), ("peak", 4, 0.0),
        ("hmax", 1, -np.inf), ("hmin", 1, np.inf), ("prev_tau", 4, 0.0), ("prev_c", 1, 0.0), ("div", 1, np.inf))


def _split_acc(v, sizes):
    out, off = {}, 0
    for name, size in sizes:
        out[name] = v[off:off + size]
        off += size
    return out


def _metric_update(a: dict, k, t, x_next, o: dict, n_x: int) -> dict:
    """The accumulators after one step (``a``: before it; ``o``: the step's outputs at ``t = k dt``)."""
    first = k == 0
    c = o["contact"] > 0.5
    ef = o["lambda_d"] - o["lambda_h"]
    onset = ca.logic_and(c, ca.logic_or(first, ca.logic_not(a["prev_c"])))
    new_onset = ca.logic_and(onset, a["cs"] == np.inf)
    tau = o["tau"]
    # diverged_rows: non-finite or beyond DIVERGENCE_LIMIT <=> not (|x_i| <= limit); NaN compares false
    bad = ca.sum1(ca.fabs(x_next) <= DIVERGENCE_LIMIT) < n_x
    upd = {
        "se_X": a["se_X"] + (o["X_d"] - o["X_T"]) ** 2,
        "se_f": a["se_f"] + ef ** 2,
        "tv": a["tv"] + ca.if_else(first, 0 * tau, ca.fabs(tau - a["prev_tau"])),
        "tec": a["tec"] + ca.sum1(ca.fabs(tau * o["nu"])),
        "max_ef": ca.fmax(a["max_ef"], ca.if_else(c, ca.fabs(ef), 0)),
        "max_nh": ca.fmax(a["max_nh"], ca.fabs(o["nonholonomic"])),
        "max_th": ca.fmax(a["max_th"], ca.if_else(c, ca.fabs(o["Theta"]), 0)),
        "max_pen": ca.fmax(a["max_pen"], ca.if_else(c, 0, -o["Theta"])),
        "onset_gap": ca.if_else(new_onset, o["gap_before"], a["onset_gap"]),
        "onset_vn": ca.if_else(new_onset, o["vn_before"], a["onset_vn"]),
        "cs": ca.if_else(new_onset, o["t"], a["cs"]),
        "switches": a["switches"] + ca.if_else(first, 0, ca.fabs(c - a["prev_c"])),
        "min_lam": ca.fmin(a["min_lam"], ca.if_else(c, o["lambda_h"], np.inf)),
        "peak": ca.fmax(a["peak"], ca.fabs(tau)),
        "hmax": ca.fmax(a["hmax"], o["q"][2]),
        "hmin": ca.fmin(a["hmin"], o["q"][2]),
        "prev_tau": tau, "prev_c": c,
        "div": ca.if_else(ca.logic_and(bad, a["div"] == np.inf), t, a["div"]),
    }
    return {name: upd[name] for name, _, _ in _ACC}


def nested_fold(F: ca.Function, n: int, base: int = 10) -> ca.Function:
    """``F`` applied ``n`` times to its one input (``F.fold(n)``), as folds of folds of ``base`` steps.

    ``Function.fold(n)`` is a ``mapaccum`` that keeps every intermediate accumulator: for a
    12,000-step run of a 108-entry accumulator its generated code writes a 108 x 10,000 work
    array (8.6 MB per run and thread, beyond the L2 cache, copied level by level). A fold of
    folds keeps ``base`` columns per level, ~35 kB in all, and evaluates the same operations
    in the same order (bit-identical results, tested).
    """
    if n <= base:
        return F.fold(n)
    inner = nested_fold(F, base, base)
    outer = nested_fold(inner, n // base, base)
    if n % base == 0:
        return outer
    acc = ca.MX.sym("acc", F.sparsity_in(0))
    return ca.Function(f"{F.name()}_fold{n}", [acc], [F.fold(n % base)(outer(acc))])


@functools.lru_cache(maxsize=8)
def _cached_run_function(loop: ClosedLoop) -> ca.Function:
    return batch_run_function(loop)


def _acc_slots(loop: ClosedLoop) -> tuple:
    """The accumulator of one run: the state, the step count and the running metrics."""
    return (("x", loop.n_x), ("k", 1)) + tuple((name, size) for name, size, _ in _ACC)


def _acc_init(loop: ClosedLoop, x0):
    """The accumulator before the first step of a run from ``x0``."""
    return ca.vertcat(x0, 0, *[ca.DM.ones(size) * init for _, size, init in _ACC])


@functools.lru_cache(maxsize=8)
def run_parts(loop: ClosedLoop) -> tuple[ca.Function, ca.Function]:
    """``(casmm_run_step, casmm_run_final)``: one step of a run with its metrics, and the metrics at the end.

    ``casmm_run_step(acc, ref, g, p_ctrl, p_plant, scales) -> acc_next`` advances the accumulator
    ``[x, k, running metrics]`` by :attr:`ClosedLoop.step_tabulated` at ``t = k dt`` (``ref``: the
    reference row of step ``k``, :attr:`ClosedLoop.reference`); ``casmm_run_final(acc) -> (metrics,
    diverged_at)`` turns the accumulator after the last step into :data:`METRIC_KEYS` (divided by the
    step count ``k``, the horizon length). The compiled batch drives the first from C with the horizon
    a runtime input (:mod:`casmm.steplib`); :func:`batch_run_function` folds the same two.
    """
    sc = loop.scenario
    dt, n_x, n_g = sc.dt, loop.n_x, loop.controller.n_g
    n_p = len(PARAM_NAMES)
    slots = _acc_slots(loop)
    n_acc = sum(s for _, s in slots)

    # the running metrics as one SX Function of (S, k, x_next, this step's outputs): one call per step
    acc_slots = tuple((name, size) for name, size, _ in _ACC)
    S = ca.SX.sym("S", sum(size for _, size in acc_slots))
    ks, xs = ca.SX.sym("k"), ca.SX.sym("x_next", n_x)
    used = ("t", "tau", "lambda_h", "lambda_d", "X_T", "X_d", "q", "nu", "contact", "Theta", "nonholonomic",
            "gap_before", "vn_before")
    sizes = dict(OUTPUTS)
    os_ = {name: ca.SX.sym(name, sizes[name]) for name in used}
    update = ca.Function("casmm_run_metrics", [S, ks, xs, *os_.values()],
                         [ca.vertcat(*[v for v in _metric_update(_split_acc(S, acc_slots), ks, ks * dt, xs, os_,
                                                                   n_x).values()])],
                         {"cse": True})

    A = ca.MX.sym("acc", n_acc)
    R = ca.MX.sym("ref", loop.n_ref)
    g, pc, pp, scl = ca.MX.sym("g", n_g), ca.MX.sym("p_ctrl", n_p), ca.MX.sym("p_plant", n_p), ca.MX.sym("scales", 2)
    a = _split_acc(A, slots)
    k = a["k"]
    t = k * dt                     # = numpy's arange(n) * dt, bit for bit (k is an exact integer)
    res = loop.step_tabulated(a["x"], t, R, g, pc, pp, scl)
    x_next, o = res[0], dict(zip((name for name, _ in OUTPUTS), res[1:]))
    S_next = update(A[n_x + 1:], k, x_next, *[o[name] for name in used])
    acc_step = ca.Function("casmm_run_step", [A, R, g, pc, pp, scl], [ca.vertcat(x_next, k + 1, S_next)],
                           ["acc", "ref", "g", "p_ctrl", "p_plant", "scales"], ["acc_next"])

    Af = ca.MX.sym("acc", n_acc)
    f = _split_acc(Af, slots)
    n = f["k"]                     # the number of steps taken: an exact integer, as the horizon length
    se = f["se_X"]  # X_T order (y, z, x), as in compute_metrics
    m = {"rmse_x": ca.sqrt(se[2] / n), "rmse_y": ca.sqrt(se[0] / n), "rmse_z": ca.sqrt(se[1] / n),
         "rmse_f": ca.sqrt(f["se_f"] / n), "tec": f["tec"] * dt, "max_force_err": f["max_ef"],
         "max_nonholonomic": f["max_nh"], "max_theta_contact": f["max_th"], "max_penetration_free": f["max_pen"],
         "onset_gap": f["onset_gap"], "onset_normal_velocity": f["onset_vn"], "contact_start": f["cs"],
         "n_contact_switches": f["switches"], "min_lambda_contact": f["min_lam"],
         "peak_tau": ca.mmax(f["peak"]), "heading_range": f["hmax"] - f["hmin"]}
    for i, name in enumerate(("tauL", "tauR", "tau1", "tau2")):
        m[f"tv_{name}"] = f["tv"][i]
        m[f"peak_{name}"] = f["peak"][i]
    final = ca.Function("casmm_run_final", [Af], [ca.vertcat(*[m[k] for k in METRIC_KEYS]), f["div"]],
                        ["acc"], ["metrics", "diverged_at"])
    return acc_step, final


def batch_run_function(loop: ClosedLoop) -> ca.Function:
    """``casmm_run(x0, g, p_ctrl, p_plant, scales) -> (metrics, diverged_at)`` for one run of ``loop``.

    :func:`run_parts` folded over the scenario's horizon in CasADi (the VM backend of
    :class:`BatchSimulator`; the compiled backend drives the same parts from C). ``metrics`` is
    the column of :data:`METRIC_KEYS` (raw: the post-processing of :meth:`BatchSimulator.run` turns
    the "no contact" sentinels into compute_metrics' values); ``diverged_at`` is ``k dt`` of the
    first state row ``X[k]`` that fails the divergence test, or ``inf``.
    """
    sc = loop.scenario
    n_x, n_g, n_p = loop.n_x, loop.controller.n_g, len(PARAM_NAMES)
    acc_step, final = run_parts(loop)
    n_acc = acc_step.nnz_in(0)
    # the runtime inputs ride in the fold's accumulator, one column per run (never repeated per step)
    B = ca.MX.sym("acc", n_acc + n_g + 2 * n_p + 2)
    A, rest = B[0:n_acc], B[n_acc:]
    g, pc, pp, scl = rest[0:n_g], rest[n_g:n_g + n_p], rest[n_g + n_p:n_g + 2 * n_p], rest[n_g + 2 * n_p:]
    t = A[n_x] * sc.dt
    step = ca.Function("casmm_run_step_vm", [B], [ca.vertcat(acc_step(A, loop.reference(t), g, pc, pp, scl), rest)],
                       ["acc"], ["acc_next"])
    horizon = nested_fold(step, sc.n_steps)
    x0, g0 = ca.MX.sym("x0", n_x), ca.MX.sym("g", n_g)
    pc0, pp0, sc0 = ca.MX.sym("p_ctrl", n_p), ca.MX.sym("p_plant", n_p), ca.MX.sym("scales", 2)
    out = horizon(ca.vertcat(_acc_init(loop, x0), g0, pc0, pp0, sc0))
    return ca.Function("casmm_run", [x0, g0, pc0, pp0, sc0], final(out[0:n_acc]),
                       ["x0", "g", "p_ctrl", "p_plant", "scales"], ["metrics", "diverged_at"])


def legacy_batch_function(loop: ClosedLoop, flags: tuple[str, ...] = EXACT_FLAGS) -> ca.Function:
    """casmm 0.4's compiled batch run: :func:`batch_run_function` (horizon and reference baked in) as C.

    The baseline ``casmm bench`` divides the batch's CPU per run by (map it with
    ``.map(n, "thread", threads)``); the same numbers as :meth:`BatchSimulator.run`, bit for bit.
    :class:`BatchSimulator` does not use it.
    """
    from casmm.compiled import compile_keyed

    key = "casmm_run-legacy-1\0" + "\0".join(function_key(f) for f in run_parts(loop)) + f"\0{loop.scenario.n_steps}"
    return compile_keyed(key, lambda: batch_run_function(loop), name="casmm_run", flags=flags)


@dataclass(frozen=True)
class BatchResult:
    """Metrics of N closed-loop runs.

    Attributes
    ----------
    n : int
        Number of runs.
    metrics : dict of str -> numpy.ndarray (n,)
        :data:`METRIC_KEYS`; a diverged run's entries are NaN.
    diverged_at : numpy.ndarray (n,)
        Time (s) ``k dt`` of the first state row that fails the divergence test
        (:func:`casmm.loop.integrate.first_divergence`), NaN for a run that stayed bounded.
    trajectories : dict of int -> SimResult
        Full trajectories of the indices asked for with ``keep``.
    wall_s : float
        Wall time of the mapped call (all N runs).
    """

    n: int
    metrics: dict
    diverged_at: np.ndarray
    trajectories: dict = field(default_factory=dict)
    wall_s: float = float("nan")

    @property
    def ok(self) -> np.ndarray:
        """(n,) bool: runs that did not diverge."""
        return np.isnan(self.diverged_at)


def _is_record_sequence(value, record_type) -> bool:
    return isinstance(value, (list, tuple)) and len(value) > 0 and all(isinstance(v, record_type) for v in value)


class BatchSimulator:
    """N closed loops of one structure (controller, scenario, SimOptions) in one call of one mapped Function.

    Parameters
    ----------
    loop : ClosedLoop
        The structure; its gains, nominal parameters, scenario scales and initial state are the
        defaults of every run.
    backend : {"compiled", "vm"}
        ``compiled``: the per-run Function as generated C (:func:`casmm.compiled.compile_keyed`,
        cached on disk), ``vm``: the CasADi virtual machine.
    threads : int, optional
        Threads of ``Function.map(N, "thread", threads)``; default the CPUs this process may use.
    flags : tuple of str
        Compiler flags of the per-run library (:func:`casmm.compiled.compile_keyed`):
        :data:`DEFAULT_FLAGS` (the single runs' numbers) or e.g. :data:`FAST_FLAGS`.
    """

    def __init__(self, loop: ClosedLoop, *, backend: str = "compiled", threads: int | None = None,
                 flags: tuple[str, ...] = DEFAULT_FLAGS):
        if not isinstance(loop, ClosedLoop):
            raise ConfigError(f"loop: expected a ClosedLoop, got {type(loop).__name__}")
        modes.check_mode("backend", backend, modes.BACKENDS)
        if threads is None:
            threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        if not (isinstance(threads, (int, np.integer)) and not isinstance(threads, bool) and threads >= 1):
            raise ConfigError(f"threads: expected an integer >= 1 or None, got {threads!r}")
        self.loop, self.backend, self.threads, self.flags = loop, backend, int(threads), tuple(flags)
        self._maps: dict[int, ca.Function] = {}

    @functools.cached_property
    def run_function(self) -> ca.Function:
        """The per-run Function of the VM backend (:func:`batch_run_function`, the horizon baked in)."""
        return _cached_run_function(self.loop)

    @functools.cached_property
    def library(self) -> StepLibrary:
        """The compiled backend's library: :func:`run_parts`, driven from C (:mod:`casmm.steplib`).

        Keyed on the parts' generated C, so one library serves every horizon length, batch size
        and trajectory of this loop structure; a cache hit (e.g. in a fresh sweep worker) loads it
        without compiling.
        """
        parts = run_parts(self.loop)
        key = "casmm_batch-1\0" + "\0".join(function_key(f) for f in parts)
        return compile_step_library(key, lambda: list(parts), name="casmm_batch",
                                    names=[f.name() for f in parts], flags=self.flags)

    def _mapped(self, n: int) -> ca.Function:
        if n not in self._maps:
            f = self.run_function
            self._maps[n] = f if n == 1 else f.map(n, "thread", min(self.threads, n))
        return self._maps[n]

    def _run_compiled(self, inp: dict) -> tuple[np.ndarray, np.ndarray]:
        """Metrics (len(METRIC_KEYS), N) and diverged_at (N,) of the runs, driven from C in threads."""
        loop, lib, n = self.loop, self.library, inp["n"]
        n_steps = loop.scenario.n_steps
        _, R = loop.reference_table(n_steps)
        A0 = np.asarray(_acc_init(loop, np.zeros(loop.n_x)), dtype=float).ravel()
        n_acc = A0.size
        acc_end = np.empty((n, n_acc))
        cols = {k: np.ascontiguousarray(inp[k].T) for k in ("x0", "g", "p_ctrl", "p_plant", "scales")}

        def one(j):
            a0 = A0.copy()
            a0[:loop.n_x] = cols["x0"][j]
            out = np.empty(n_acc)
            lib.drive("casmm_run_step", n_steps, [(a0, True), (R, True)] + [(cols[k][j], False) for k in
                                                                             ("g", "p_ctrl", "p_plant", "scales")],
                      [out], acc=(0, 0), fold=True)
            acc_end[j] = out

        threads = min(self.threads, n)
        if threads == 1:
            for j in range(n):
                one(j)
        else:
            # ctypes releases the GIL during the C loop, so the threads run in parallel
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(one, range(n)))
        M, D = np.empty((n, len(METRIC_KEYS))), np.empty(n)
        lib.drive("casmm_run_final", n, [(acc_end, True)], [M, D])
        return M.T, D

    # ------------------------------------------------------------------ inputs
    def _rows(self, name, value, size, record_type, to_vector, default):
        """``value`` as an (m, size) float array, m = 1 for one value (broadcast) or the number of runs."""
        if value is None:
            return np.asarray(default, dtype=float).reshape(1, size)
        if isinstance(value, record_type):
            return to_vector(value).reshape(1, size)
        if _is_record_sequence(value, record_type):
            return np.stack([to_vector(v) for v in value])
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            kinds = record_type if isinstance(record_type, tuple) else (record_type,)
            kind = " or ".join(k.__name__ for k in kinds if k is not type(None)) or f"vector of {size}"
            raise ConfigError(f"{name}: expected a {kind}, a sequence of them or an (N, {size}) array, "
                              f"got {type(value).__name__}") from None
        if arr.ndim == 1 and arr.size == size:
            arr = arr.reshape(1, size)
        if arr.ndim != 2 or arr.shape[1] != size or arr.shape[0] == 0:
            raise ConfigError(f"{name}: expected ({size},) or (N, {size}) values, got shape {arr.shape}")
        return arr

    def inputs(self, gains=None, params_ctrl=None, params_plant=None, scales=None, x0=None) -> dict:
        """The per-run inputs as ``name -> (size, N)`` arrays (columns: runs) and ``n``.

        Raises
        ------
        ConfigError
            A value of the wrong type or shape, or two inputs with different numbers of runs (> 1).
        """
        loop = self.loop
        ctrl, n_p = loop.controller, len(PARAM_NAMES)
        gtype = type(ctrl.gains)
        base = getattr(ctrl, "base", None)
        gtypes = (gtype,) if base is None else (gtype, type(base.gains))

        def gvec(rec):
            return pack_inputs(ctrl, loop.scenario, loop.params, gains=rec)["g"]

        default = pack_inputs(ctrl, loop.scenario, loop.params)
        rows = {
            "x0": self._rows("x0", x0, loop.n_x, type(None), None, loop.initial_state()),
            "g": self._rows("gains", gains, ctrl.n_g, gtypes, gvec, default["g"]),
            "p_ctrl": self._rows("params_ctrl", params_ctrl, n_p, RobotParams, RobotParams.vector, default["p_ctrl"]),
            "p_plant": self._rows("params_plant", params_plant, n_p, RobotParams, RobotParams.vector,
                                  default["p_plant"]),
            "scales": self._rows("scales", scales, 2, type(None), None, default["scales"]),
        }
        counts = {k: v.shape[0] for k, v in rows.items()}
        n = max(counts.values())
        bad = {k: m for k, m in counts.items() if m not in (1, n)}
        if bad:
            raise ConfigError(f"batch inputs: every input must hold one value or N = {n} values; got "
                              + ", ".join(f"{k}: {m}" for k, m in bad.items()))
        for k, v in rows.items():
            if not np.isfinite(v).all():
                raise ConfigError(f"{k}: expected finite numbers")
        # one column per run (a broadcast value is repeated N times, not 12,000 times)
        return {"n": n, **{k: np.ascontiguousarray(np.broadcast_to(v, (n, v.shape[1])).T) for k, v in rows.items()}}

    # ------------------------------------------------------------------ running
    def run(self, gains=None, params_ctrl=None, params_plant=None, scales=None, x0=None, *,
            keep: Sequence[int] = ()) -> BatchResult:
        """Simulate N runs and return their metrics (and the trajectories of ``keep``).

        Parameters
        ----------
        gains : Gains, sequence of Gains or array (N, n_g), optional
        params_ctrl, params_plant : RobotParams, sequence of RobotParams or array (N, 25), optional
        scales : array (2,) or (N, 2), optional
            ``(ext_scale, unc_scale)`` of the scenario's disturbance.
        x0 : array (n_x,) or (N, n_x), optional
            Closed-loop initial states ``[plant state, controller state, measured force, contact]``.
        keep : sequence of int
            Run indices whose full trajectories are returned as :class:`SimResult`
            (re-simulated with :meth:`ClosedLoop.simulate_inputs`, same arithmetic).

        Each input is None (the loop's default for all runs), one value (broadcast to all) or
        N values; N is the longest given.
        """
        inp = self.inputs(gains, params_ctrl, params_plant, scales, x0)
        n = inp["n"]
        keep = list(keep)
        for i in keep:
            if not (isinstance(i, (int, np.integer)) and 0 <= i < n):
                raise ConfigError(f"keep: expected run indices in [0, {n}), got {i!r}")
        t0 = time.perf_counter()
        if self.backend == "compiled":
            M, D = self._run_compiled(inp)
        else:
            M, D = self._mapped(n)(inp["x0"], inp["g"], inp["p_ctrl"], inp["p_plant"], inp["scales"])
        wall = time.perf_counter() - t0
        M = np.asarray(M, dtype=float).reshape(len(METRIC_KEYS), n)
        D = np.asarray(D, dtype=float).reshape(n)
        metrics = dict(zip(METRIC_KEYS, M.copy()))
        # compute_metrics' values where there was no contact (the accumulators hold sentinels)
        no_onset = ~np.isfinite(metrics["contact_start"])
        for key in ("contact_start", "onset_gap", "onset_normal_velocity"):
            metrics[key][no_onset] = np.nan
        ml = metrics["min_lambda_contact"]
        ml[np.isposinf(ml)] = 0.0
        diverged = np.isfinite(D)
        for v in metrics.values():
            v[diverged] = np.nan
        diverged_at = np.where(diverged, D, np.nan)
        traj = {}
        for i in keep:
            traj[int(i)] = self.loop.simulate_inputs(
                {k: inp[k][:, i] for k in ("x0", "g", "p_ctrl", "p_plant", "scales")}, self.backend, check=False)
        return BatchResult(n=n, metrics=metrics, diverged_at=diverged_at, trajectories=traj, wall_s=wall)
