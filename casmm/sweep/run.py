"""Evaluating samples of a sweep: from a drawn :class:`~casmm.sweep.spec.Sample` to store columns.

One :class:`Evaluator` per (spec, process): it builds each *structure's* loop once and reuses it
for every chunk the process runs. A structure is what changes the Function, not its inputs:

* ``("continuous",)`` — the paper's loop, :class:`~casmm.loop.ClosedLoop` run through
  :class:`~casmm.loop.batch.BatchSimulator` (a chunk = one mapped call);
* ``("sampled", delay, rate)`` — :class:`~casmm.loop.SampledLoop` (scheduled contact, or the
  compliant wall when the spec draws ``wall_k``), one run after the other; the wall's stiffness
  and damping are runtime inputs of its step, so they do not split structures.

What a sample sets (casmm.sweep.spec lists the variables):

* ``params_plant`` — :meth:`RobotParams.paper` with each ``p.<field>`` applied as a relative
  error; ``params_ctrl`` stays nominal (the model error is the true plant's);
* ``scales`` — ``(scale, scale)``, the Section 4 disturbance as the paper's conditions scale it;
* ``x0`` — :func:`initial_configuration` of the tip and heading errors (only when the spec
  draws them; otherwise the loop's own initial state, bit for bit);
* ``gains`` — the base gains with each ``g.<gain>.<j>`` applied as a relative error.

:func:`run_chunk` is the unit of work every executor ships (a top-level function of plain
arguments, so a process pool or a Dask worker can import and call it).
"""

from __future__ import annotations

import functools
import time

import casadi as ca
import numpy as np

from casmm.control import make_controller
from casmm.control.gains import GAIN_TYPES, gain_vector, load_gains
from casmm._linalg import spd_solve
from casmm.errors import ConfigError
from casmm.loop import (
    ClosedLoop,
    SampledLoop,
    SimOptions,
    SimResult,
    compute_metrics,
    first_divergence,
)
from casmm.loop.batch import METRIC_KEYS, BatchSimulator
from casmm.loop.sampled import result_from_arrays
from casmm.model import model_functions
from casmm.params import PARAM_NAMES, RobotParams, check_param_vector
from casmm.scenario import Scenario
from casmm.scenario.conditions import PAPER_CONDITION_SCALES
from casmm.scenario.disturbances import Disturbance
from casmm.scenario.trajectories import PaperTrajectory
from casmm.sweep.spec import SweepSpec, spec_from_dict

__all__ = ["Evaluator", "run_chunk", "payload_of", "evaluator", "resolve_gains", "initial_configuration",
           "initial_configurations", "METRIC_KEYS"]

#: Gauss-Newton iterations of :func:`initial_configuration`: the map is smooth and the offsets are
#: centimetres, so the error squares each step (1e-2 -> 1e-4 -> 1e-8 -> 1e-16 m); 6 leave a margin,
#: and the residual is checked.
_IK_ITERS = 6

#: Largest tip residual (m) :func:`initial_configurations` accepts.
_IK_TOL = 1e-9


@functools.lru_cache(maxsize=1)
def _tip_jacobian() -> ca.Function:
    """``(q, p) -> (X_T, dX_T/dq)`` from the model's own ``X_T`` (eq. (40))."""
    q, p = ca.SX.sym("q", 5), ca.SX.sym("p", len(PARAM_NAMES))
    X = model_functions().X_T(q, p)
    return ca.Function("casmm_sweep_tip", [q, p], [X, ca.jacobian(X, q)], {"cse": True})


@functools.lru_cache(maxsize=1)
def _ik_function() -> ca.Function:
    """``(q0, dtip, dheading, p) -> (q, residual)``: :func:`initial_configuration` as one SX Function.

    The heading is set, then :data:`_IK_ITERS` minimum-norm Gauss-Newton steps on
    ``(x, y, theta_1, theta_2)``: ``dq = J^T (J J^T)^{-1} r`` (``J J^T`` is 3x3 SPD away from
    singular arm poses: :func:`casmm._linalg.spd_solve`). One Function, so a chunk solves all its
    samples in one mapped call, and each column's arithmetic is the same in any chunk (replay).
    """
    q0, dtip, dh, p = ca.SX.sym("q0", 5), ca.SX.sym("dtip", 3), ca.SX.sym("dheading"), ca.SX.sym("p", len(PARAM_NAMES))
    tip = _tip_jacobian()
    target = tip(q0, p)[0] + ca.vertcat(dtip[1], dtip[2], dtip[0])     # X_T order (y, z, x)
    free = [0, 1, 3, 4]
    q = ca.vertcat(q0[0], q0[1], q0[2] + dh, q0[3], q0[4])
    for _ in range(_IK_ITERS):
        X, J = tip(q, p)
        Jf = J[:, free]
        dq = Jf.T @ spd_solve(Jf @ Jf.T, target - X)
        q = ca.vertcat(q[0] + dq[0], q[1] + dq[1], q[2], q[3] + dq[2], q[4] + dq[3])
    res = ca.mmax(ca.fabs(target - tip(q, p)[0]))
    return ca.Function("casmm_sweep_ik", [q0, dtip, dh, p], [q, res], ["q0", "dtip", "dheading", "p"],
                       ["q", "residual"], {"cse": True})


def initial_configurations(q0, dtip, dheading, p) -> np.ndarray:
    """(N, 5) configurations: row ``j`` has its tip ``dtip[j]`` (m, world ``(x, y, z)``) from the tip of
    ``q0`` and its heading ``theta0 + dheading[j]``, for plant parameters ``p[j]`` (N, 25).

    The heading is set first (the platform turns about its own origin); then Gauss-Newton steps on
    ``(x, y, theta_1, theta_2)`` put the tip at ``X_T(q0) + dtip`` (:func:`_ik_function`, mapped
    over the rows in one call). Deterministic: a row's bits do not depend on the other rows.

    Raises
    ------
    ConfigError
        A tip that cannot be placed there (residual above 1e-9 m).
    """
    dtip = np.atleast_2d(np.asarray(dtip, dtype=float))
    n = dtip.shape[0]
    dh = np.asarray(dheading, dtype=float).reshape(1, n)
    P = np.atleast_2d(np.asarray(p, dtype=float))
    f = _ik_function()
    Q, R = f.map(n)(np.asarray(q0, dtype=float).reshape(5, 1), dtip.T, dh, P.T) if n > 1 else f(q0, dtip.T, dh, P.T)
    Q, R = np.asarray(Q).T, np.asarray(R).ravel()
    bad = ~(R < _IK_TOL)
    if bad.any():
        j = int(np.argmax(bad))
        raise ConfigError(f"initial errors: tip offset {dtip[j].tolist()} m with heading offset {dh[0, j]} rad cannot "
                          f"be reached (residual {R[j]:.3g} m)")
    return Q


def initial_configuration(q0, dtip, dheading: float, p) -> np.ndarray:
    """One row of :func:`initial_configurations`: ``q`` with the tip ``dtip`` (m, world ``(x, y, z)``) from
    the tip of ``q0`` and the heading ``theta0 + dheading``."""
    return initial_configurations(q0, [dtip], [dheading], [p])[0]


def resolve_gains(spec: SweepSpec):
    """The base gains record of ``spec.gains`` (``default``: the controller's own)."""
    if spec.gains == "default":
        return make_controller(spec.controller).gains
    return load_gains(spec.gains, spec.controller)


class Evaluator:
    """The samples of one spec, evaluated; loops built once per structure (this object's lifetime).

    Parameters
    ----------
    spec : SweepSpec
    base_gains : dict, optional
        ``to_dict()`` of the base gains (what a worker receives instead of the file);
        default :func:`resolve_gains`.
    threads : int
        Threads of the batch Function (``Function.map(N, "thread", threads)``).
    """

    def __init__(self, spec: SweepSpec, base_gains: dict | None = None, threads: int = 1):
        self.spec, self.threads = spec, int(threads)
        gtype = GAIN_TYPES[spec.controller]
        self.base_gains = gtype.from_dict(base_gains) if base_gains is not None else resolve_gains(spec)
        self.controller = make_controller(spec.controller, self.base_gains)
        s0 = PAPER_CONDITION_SCALES[spec.condition]
        traj = PaperTrajectory(*spec.horizon) if spec.horizon else PaperTrajectory()
        self.scenario = Scenario(name=f"sweep-{spec.name}", trajectory=traj, disturbance=Disturbance(s0, s0),
                                 dt=spec.dt)
        self.nominal = RobotParams.paper()
        self.var = spec.var
        self._loops: dict = {}
        self._params = [k[2:] for k in self.var if k.startswith("p.")]
        self._gains = [k for k in self.var if k.startswith("g.")]
        self._initial = any(k.startswith("tip.") or k == "heading" for k in self.var)
        self._nominal_vector = self.nominal.vector()

    # ---------------------------------------------------------------- inputs of one sample
    def structure(self, values: dict) -> tuple:
        """The loop structure of a sample (see the module docstring)."""
        if not self.spec.sampled:
            return ("continuous",)
        rate = values.get("rate", 1.0 / self.spec.dt)
        return ("sampled", int(values.get("delay", 0)), float(rate))

    def params_plant(self, values: dict) -> RobotParams:
        """The true plant's base parameters of a sample."""
        if not self._params:
            return self.nominal
        ch = {n: getattr(self.nominal, n) * (1.0 + values[f"p.{n}"]) for n in self._params}
        if "I_w_xx" in ch:
            ch["I_w_yy"] = ch["I_w_xx"]  # the wheel stays axisymmetric (RobotParams)
        return self.nominal.replace(**ch)

    def params_vector(self, values: dict) -> np.ndarray:
        """:meth:`params_plant` as the :data:`PARAM_NAMES` vector, checked as RobotParams checks its fields
        (``casmm.params.check_param_vector``) without building the record (the batch path)."""
        v = self._nominal_vector.copy()
        for n in self._params:
            j = PARAM_NAMES.index(n)
            v[j] = v[j] * (1.0 + values[f"p.{n}"])
        return check_param_vector(v, "params_plant")

    def gains(self, values: dict):
        """The gains record of a sample."""
        if not self._gains:
            return self.base_gains
        d = self.base_gains.to_dict()
        for key in self._gains:
            _, g, j = key.split(".")
            d[g][int(j)] = d[g][int(j)] * (1.0 + values[key])
        return type(self.base_gains).from_dict(d)

    def scales(self, values: dict) -> np.ndarray:
        s = values.get("scale", self.scenario.disturbance.ext_scale)
        return np.array([s, s], dtype=float)

    def q0s(self, vals: list, pp: list) -> list:
        """Initial configurations of samples ``vals`` with plant parameters ``pp`` (one mapped solve)."""
        init = self.scenario.initial
        if not self._initial:
            return [init.q0] * len(vals)
        dtip = [[v.get(f"tip.{a}", 0.0) for a in "xyz"] for v in vals]
        return list(initial_configurations(init.q0, dtip, [v.get("heading", 0.0) for v in vals],
                                           [p.vector() if isinstance(p, RobotParams) else p for p in pp]))

    # ---------------------------------------------------------------- loops
    def loop(self, structure: tuple):
        """The loop of ``structure`` (built on first use): a BatchSimulator or a SampledLoop."""
        if structure not in self._loops:
            spec = self.spec
            if structure[0] == "continuous":
                cl = ClosedLoop(self.controller, self.scenario, SimOptions(plant=spec.plant, substeps=spec.substeps),
                                self.nominal)
                self._loops[structure] = BatchSimulator(cl, backend=spec.backend, threads=self.threads)
            else:
                _, delay, rate = structure
                self._loops[structure] = SampledLoop(
                    self.controller, self.scenario, plant=spec.plant, dt=1.0 / rate, substeps=spec.substeps,
                    delay=delay, filter_tau=spec.filter_tau,
                    contact="compliant" if "wall_k" in self.var else "scheduled", params=self.nominal)
        return self._loops[structure]

    def _x0_continuous(self, cl: ClosedLoop, q0, p) -> np.ndarray:
        init = self.scenario.initial
        xp0 = cl.plant.initial_state(q0, np.asarray(init.nu0), p)
        return np.r_[xp0, cl.controller.initial_state(), 0.0, 0.0]

    def _x0_sampled(self, sl: SampledLoop, q0, p: RobotParams) -> np.ndarray:
        init = self.scenario.initial
        xp0 = sl.plant.initial_state(q0, np.asarray(init.nu0), p.vector())
        return np.r_[xp0, 0.0, sl.controller.initial_state(), np.zeros(sl.n_sensor)]

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, indices) -> dict:
        """Store columns of the samples ``indices`` (grouped by structure, returned in the given order).

        Columns: ``index``, ``seed``, ``structure``, ``in.<variable>``, :data:`METRIC_KEYS`,
        ``diverged_at`` (s, NaN if the run stayed bounded), ``wall_s`` (the chunk's wall time
        divided among its samples).
        """
        spec = self.spec
        idx = [int(i) for i in indices]
        samples = [spec.sample(i) for i in idx]
        t0 = time.perf_counter()
        groups: dict = {}
        for pos, s in enumerate(samples):
            groups.setdefault(self.structure(s.values), []).append(pos)
        n = len(idx)
        met = {k: np.full(n, np.nan) for k in METRIC_KEYS}
        div = np.full(n, np.nan)
        for structure, pos in groups.items():
            vals = [samples[j].values for j in pos]
            if structure[0] == "continuous":
                m, d, _ = self._run_batch(structure, vals)
            else:
                m, d = self._run_sampled(structure, vals)
            for k in METRIC_KEYS:
                met[k][pos] = m[k]
            div[pos] = d
        wall = time.perf_counter() - t0
        cols = {"index": np.array(idx, dtype=np.int64), "seed": np.full(n, spec.seed, dtype=np.int64),
                "structure": [":".join(str(v) for v in self.structure(s.values)) for s in samples]}
        for name, _ in spec.variables:
            cols[f"in.{name}"] = np.array([s.values[name] for s in samples], dtype=float)
        cols.update(met)
        cols["diverged_at"] = div
        cols["wall_s"] = np.full(n, wall / max(n, 1))
        return cols

    def _run_batch(self, structure, vals, keep=()):
        sim = self.loop(structure)
        P = np.stack([self.params_vector(v) for v in vals])
        scales = np.stack([self.scales(v) for v in vals])
        x0 = None
        if self._initial:
            q0s = self.q0s(vals, P)
            x0 = np.stack([self._x0_continuous(sim.loop, q, p) for q, p in zip(q0s, P)])
        g = np.stack([gain_vector(self.gains(v)) for v in vals]) if self._gains else None
        res = sim.run(gains=g, params_plant=P, scales=scales, x0=x0, keep=keep)
        return res.metrics, res.diverged_at, res

    def _run_sampled_one(self, structure, v):
        sl = self.loop(structure)
        p = self.params_plant(v)
        wall = (v.get("wall_k", 0.0), v.get("wall_c", 0.0))
        inp = sl.inputs(self.gains(v), self.scales(v), wall, params_plant=p)
        x0 = self._x0_sampled(sl, self.q0s([v], [p])[0], p)
        X, Y = sl.simulate(x0, sl.n_steps, inp, 0.0, self.spec.backend)
        res = result_from_arrays(X, Y, sl.dt)
        return res, first_divergence(res.x)

    def _run_sampled(self, structure, vals):
        m = {k: np.full(len(vals), np.nan) for k in METRIC_KEYS}
        d = np.full(len(vals), np.nan)
        for j, v in enumerate(vals):
            res, k = self._run_sampled_one(structure, v)
            if k is not None:
                d[j] = k * res.dt
                continue
            mm = compute_metrics(res)
            for key in METRIC_KEYS:
                m[key][j] = mm[key]
        return m, d

    # ---------------------------------------------------------------- replay
    def replay(self, index: int) -> SimResult:
        """Sample ``index`` rerun with its full trajectories.

        ``provenance["sweep"]`` holds the index, the drawn values, the structure and the metrics
        and ``diverged_at`` as the sweep computes them (continuous loop: the BatchSimulator's
        in-Function metrics of a one-run batch, the same compiled per-run Function as in the
        sweep, hence the same bits as the store row; sampled loop: :func:`compute_metrics`).
        """
        s = self.spec.sample(index)
        structure = self.structure(s.values)
        if structure[0] == "continuous":
            m, d, res = self._run_batch(structure, [s.values], keep=(0,))
            out = res.trajectories[0]
            metrics, div = {k: float(v[0]) for k, v in m.items()}, float(d[0])
        else:
            out, k = self._run_sampled_one(structure, s.values)
            div = float("nan") if k is None else k * out.dt
            mm = compute_metrics(out) if k is None else {}
            metrics = {key: float(mm.get(key, np.nan)) for key in METRIC_KEYS}
        out.provenance["sweep"] = {"name": self.spec.name, "index": int(index), "seed": self.spec.seed,
                                   "structure": ":".join(str(v) for v in structure), "values": s.values,
                                   "metrics": metrics, "diverged_at": div}
        return out


# one Evaluator per (spec, gains, threads) and process: the loops are built once per worker
_EVALUATORS: dict = {}


def evaluator(payload: dict, threads: int = 1) -> Evaluator:
    """The process's :class:`Evaluator` for ``payload`` (``{"spec": ..., "gains": ...}``), built on first use."""
    from casmm.store import digest

    key = (digest(payload), int(threads))
    if key not in _EVALUATORS:
        _EVALUATORS.clear()  # one sweep at a time per process: free the previous one's loops
        _EVALUATORS[key] = Evaluator(spec_from_dict(payload["spec"], "sweep payload"), payload["gains"], threads)
    return _EVALUATORS[key]


def run_chunk(payload: dict, indices, threads: int = 1) -> dict:
    """Store columns of ``indices`` (:meth:`Evaluator.evaluate`): the unit of work of every executor.

    ``payload`` is ``{"spec": SweepSpec.to_dict(), "gains": base gains to_dict(), "code": digest}`` —
    plain data, so it pickles to a process pool or a Dask worker, and a worker on another host needs
    no gains file. ``code`` (optional) is the driver's :func:`casmm.sweep.store.code_digest`: a worker
    whose sources differ refuses the chunk (its rows would be stored under the wrong key).
    """
    if payload.get("code") is not None:
        from casmm.sweep.store import code_digest

        if code_digest() != payload["code"]:
            raise ConfigError(f"sweep worker: runs casmm code {code_digest()[:12]}, the sweep was started with "
                              f"{payload['code'][:12]}; install the same casmm on every worker")
    return evaluator(payload, threads).evaluate(indices)


def payload_of(spec: SweepSpec) -> dict:
    """The plain-data form of ``spec`` a worker receives: the spec and its base gains (not the file name)."""
    d = spec.to_dict()
    gains = resolve_gains(spec).to_dict()
    d["gains"] = "default"  # the worker gets the record itself; a gains file need not exist there
    return {"spec": d, "gains": gains}
