"""The discrete adjoint of a loop's horizon: exact gradients at a few times a run's cost.

``step.mapaccum(N)`` is how every loop runs a horizon. Differentiating that mapaccum with CasADi's
reverse mode is exact but expensive: the mapaccum is nested (base 10, so a 12,000-step horizon is
five levels deep) and its reverse recomputes the forward steps at every level, and each reverse
of the step's MX graph re-evaluates its sub-Functions again. Measured on the sampled loop's
objective (2,000 steps, issue 13): a gradient cost 11.8 times a value, about what forward
differences in the 11 searched parameters would cost.

:func:`horizon_adjoint` is the textbook alternative: run the horizon forward once (the states are
its output anyway), then sweep backwards with the step's vector-Jacobian product,

    lambda_k = (d x_{k+1} / d x_k)^T lambda_{k+1} + (d y_k / d x_k)^T ybar_k,
    pbar_k   = (d x_{k+1} / d p_k)^T lambda_{k+1} + (d y_k / d p_k)^T ybar_k,

with ``lambda_N = 0`` (objectives here read the outputs, not the final state) and ``ybar_k`` the
objective's gradient with respect to the step's outputs at sample ``k``. Nothing is recomputed
across steps: one gradient costs one run plus ``N`` vector-Jacobian products of the expanded step
(an SX reverse sweep over the step's primal and adjoint, 17.4k operations against the step's 7.2k
on the sampled loop). Same derivative, different order of operations: it agrees with CasADi's
reverse mode to round-off (tests/loop/test_adjoint.py).

What the sweep carries is kept small, because its memory is its cost (issue 28): a compiled
Function's work vector is allocated at every call, and with the former sweep (a mapaccum over
reversed columns) the sampled objective's was 55 MB, above glibc's mmap threshold, so every call
took ~13,000 page faults, a quarter of the gradient's CPU time (now 30 MB and none). The sweep is
two unrolled levels of about ``sqrt(N)`` steps that take the forward run's arrays a chunk of
columns at a time in forward order and reverse time by the order of their calls (no index lists,
nothing repeated or logged per step); an input held constant over the
horizon is passed once and its adjoint summed in the accumulator; only the output rows the
objective reads and the state reaches are seeded (``rows``, :func:`active_rows`). Measured on one
12 s ``ship-train`` scenario (generated C, ``EXACT_FLAGS``, CPU time, interleaved): value +
gradient 2.8 times a value, was 4.4-4.6; with the peak ratio's second direction 3.7-3.9, was 7.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import casadi as ca

from casmm.errors import ConfigError

__all__ = ["step_vjp", "horizon_adjoint", "interleave_seeds", "active_rows"]


def _check_step(step: ca.Function, wrt: Sequence[str], n_dir: int) -> None:
    names = step.name_in()
    missing = [w for w in wrt if w not in names]
    if missing:
        raise ConfigError(f"wrt: {missing} are not inputs of {step.name()} (inputs {names})")
    if not (isinstance(n_dir, int) and not isinstance(n_dir, bool) and n_dir >= 1):
        raise ConfigError(f"n_dir: expected an integer >= 1, got {n_dir!r}")
    if step.size1_in(0) != step.size1_out(0) or step.size2_in(0) != 1:
        raise ConfigError(f"step: expected the state as first input and output (a column), got "
                          f"{step.size_in(0)} -> {step.size_out(0)}")


def _seed_rows(step: ca.Function, rows: Mapping[str, Sequence[int]] | None) -> list[list[int]]:
    """Seeded rows of each output but the state (all rows of an output ``rows`` does not name)."""
    rows = dict(rows or {})
    outs = [step.name_out(i) for i in range(1, step.n_out())]
    unknown = [r for r in rows if r not in outs]
    if unknown:
        raise ConfigError(f"rows: {unknown} are not outputs of {step.name()} besides its state (outputs {outs})")
    picked = []
    for i, name in enumerate(outs, start=1):
        n = step.numel_out(i)
        try:
            sel = list(range(n)) if name not in rows else list(rows[name])
        except TypeError:
            raise ConfigError(f"rows: {name} expects a sequence of row indices, got {rows[name]!r}") from None
        if not all(isinstance(r, int) and not isinstance(r, bool) and 0 <= r < n for r in sel) \
                or len(set(sel)) != len(sel):
            raise ConfigError(f"rows: {name} expects distinct row indices in [0, {n}), got {list(rows[name])}")
        picked.append(sel)
    return picked


def _vjp_expressions(step: ca.Function, wrt: Sequence[str], n_dir: int, rows):
    """SX ``(ins, seeds, lam, adj)`` of the step's vector-Jacobian product: one reverse sweep."""
    names = step.name_in()
    sx = step.expand() if step.is_a("MXFunction") else step
    ins = sx.sx_in()
    outs = sx.call(ins)
    picked = _seed_rows(step, rows)
    seeds = [ca.SX.sym(f"adj_{step.name_out(0)}", outs[0].numel(), n_dir)]
    seeds += [ca.SX.sym(f"adj_{step.name_out(i)}", len(picked[i - 1]), n_dir) for i in range(1, step.n_out())]
    flat_out = ca.vertcat(ca.vec(outs[0]), *[ca.vec(outs[i])[picked[i - 1]] for i in range(1, step.n_out())])
    v = ca.vertcat(*seeds)
    # one reverse sweep for all of them (a jtimes per input would sweep once each)
    blocks = [ca.vec(ins[0])] + [ca.vec(ins[names.index(w)]) for w in wrt]
    both = ca.jtimes(flat_out, ca.vertcat(*blocks), v, True)
    cut = [0]
    for b in blocks:
        cut.append(cut[-1] + b.numel())
    lam, *adj = [both[cut[i]:cut[i + 1], :] for i in range(len(blocks))]
    return ins, seeds, lam, adj


def step_vjp(step: ca.Function, wrt: Sequence[str], n_dir: int = 1,
             rows: Mapping[str, Sequence[int]] | None = None) -> ca.Function:
    """The step's vector-Jacobian product for the backward sweep, as one SX Function.

    ``(lam_next[n_x x n_dir], <step inputs>, <seed of each output but the first>) ->
    (lam[n_x x n_dir], <adjoint of each input in wrt, size x n_dir>)``: the first input and output
    are the state, the accumulator of :meth:`casadi.Function.mapaccum`; ``lam_next`` is the seed of
    the step's first output (the next state). The step is expanded to SX so the reverse sweep runs
    once over one graph (an MX step's reverse re-evaluates every sub-Function it calls), and common
    subexpressions of the sweep are merged (option ``cse``: ~7 % fewer operations on the sampled loop).

    Parameters
    ----------
    step : casadi.Function
        ``(x, ...) -> (x_next, ...)`` with the state first in and out.
    wrt : sequence of str
        Names of the step inputs whose adjoints are returned (besides the state's).
    n_dir : int
        Adjoint directions swept at once (e.g. 2 for an objective and a constraint).
    rows : mapping of str to sequence of int, optional
        Per output (by name, not the state): the rows (of its column-major vector) that are seeded;
        that output's seed then has ``len(rows)`` rows. Outputs not named are seeded in full.

    Returns
    -------
    casadi.Function
    """
    _check_step(step, wrt, n_dir)
    names = step.name_in()
    ins, seeds, lam, adj = _vjp_expressions(step, wrt, n_dir, rows)
    return ca.Function(f"{step.name()}_vjp", [seeds[0]] + ins + seeds[1:], [lam] + adj,
                       ["lam_next"] + names + [f"adj_{step.name_out(i)}" for i in range(1, step.n_out())],
                       ["lam"] + [f"adj_{w}" for w in wrt], {"cse": True})


def active_rows(step: ca.Function, output: str, wrt: Sequence[str] = ()) -> list[int]:
    """Rows of a step output that depend on the state or on an input in ``wrt``.

    The other rows (the reference trajectory, the time) have a zero vector-Jacobian product, so a
    seed for them is work and memory for nothing: intersect these with the rows an objective reads
    for :func:`horizon_adjoint`'s ``rows``.

    Parameters
    ----------
    step : casadi.Function
        ``(x, ...) -> (x_next, ...)``.
    output : str
        The output's name.
    wrt : sequence of str
        Inputs, besides the state, the gradient is taken with respect to.

    Returns
    -------
    list of int
        Row indices of the output's column-major vector, ascending.
    """
    if output not in step.name_out():
        raise ConfigError(f"output: {output!r} is not an output of {step.name()} (outputs {step.name_out()})")
    _check_step(step, wrt, 1)
    sx = step.expand() if step.is_a("MXFunction") else step
    ins = sx.sx_in()
    y = ca.vec(sx.call(ins)[step.name_out().index(output)])
    active = ca.vertcat(ca.vec(ins[0]), *[ca.vec(ins[step.name_in().index(w)]) for w in wrt])
    return [r for r in range(y.numel()) if ca.depends_on(y[r], active)]


def interleave_seeds(*seeds):
    """One ``r x (n_dir N)`` per-step seed matrix from ``n_dir`` seeds of ``r x N`` each: sample
    ``k``'s block is columns ``k n_dir`` to ``k n_dir + n_dir - 1`` (what mapaccum slices per step).
    Column-major ``vertcat`` followed by ``reshape`` places them so, without an index list."""
    r, n = seeds[0].shape
    return ca.reshape(ca.vertcat(*seeds), r, len(seeds) * n)


def _sweep_step(step, wrt, n_dir, rows, summed, sizes) -> ca.Function:
    """One step of the backward sweep, ``(acc, <step inputs>, <output seeds>) -> (acc, <per-step adjoints>)``.

    ``acc`` is ``lam`` over the running sums of the ``summed`` inputs' adjoints, so the sweep
    carries the constant inputs' gradients instead of returning ``N`` columns of them.
    """
    vjp = step_vjp(step, wrt, n_dir, rows)
    n_x = step.size1_in(0)
    ins = [ca.SX.sym(vjp.name_in(i), vjp.sparsity_in(i)) for i in range(1, vjp.n_in())]
    acc = ca.SX.sym("acc", n_x + sum(sizes), n_dir)
    lam, *adj = vjp(acc[:n_x, :], *ins)
    parts, off = [lam], n_x
    for w, n in zip(summed, sizes):
        parts.append(acc[off:off + n, :] + adj[wrt.index(w)])
        off += n
    return ca.Function(f"{step.name()}_sweep", [acc] + ins,
                       [ca.vertcat(*parts)] + [a for w, a in zip(wrt, adj) if w not in summed],
                       ["acc_next"] + vjp.name_in()[1:], ["acc"] + [f"adj_{w}" for w in wrt if w not in summed],
                       {"cse": True})


def _chunk(sweep: ca.Function, n: int, per_step: list[bool], widths: list[int], name: str) -> ca.Function:
    """``n`` steps of the sweep, last step first: ``(acc, <inputs as the sweep's, n steps of columns
    for the per-step ones, forward order>) -> (acc, <per-step adjoints, forward order>)``.

    Constant inputs are passed once (a pointer in the generated code, not ``n`` copies) and only the
    chunk's final accumulator is returned, not every step's."""
    ins = [ca.MX.sym(sweep.name_in(0), sweep.sparsity_in(0))]
    ins += [ca.MX.sym(sweep.name_in(i), sweep.size1_in(i), sweep.size2_in(i) * (n if per_step[i] else 1))
            for i in range(1, sweep.n_in())]
    acc, cols = ins[0], [[] for _ in range(sweep.n_out() - 1)]
    for k in range(n - 1, -1, -1):
        args = [acc] + [v[:, k * widths[i]:(k + 1) * widths[i]] if per_step[i] else v
                        for i, v in enumerate(ins) if i > 0]
        acc, *adj = sweep.call(args)
        for c, a in zip(cols, adj):
            c.insert(0, a)
    return ca.Function(name, ins, [acc] + [ca.horzcat(*c) for c in cols],
                       sweep.name_in(), sweep.name_out())


def horizon_adjoint(step: ca.Function, n_steps: int, wrt: Sequence[str], n_dir: int = 1,
                    constant: Sequence[str] = (), rows: Mapping[str, Sequence[int]] | None = None) -> ca.Function:
    """The backward sweep of ``step.mapaccum(n_steps)``: the adjoints of ``wrt``.

    ``(x0[n_x], X[n_x x N], <step inputs but the state: per step as mapaccum's, or the step's own
    size for those in constant>,
    <output seeds but the state's, r x (n_dir N) per output, see interleave_seeds>) ->
    (lam0[n_x x n_dir], <adjoint of each wrt input>)``

    ``x0`` is the initial state and ``X`` the horizon's next states as ``mapaccum`` returns them
    (``x_1 .. x_N``; the last is not read). The seed of the final state is zero. ``lam0`` is the
    gradient with respect to the initial state. A ``wrt`` input in ``constant`` (held constant over
    the horizon) gets its gradient, ``size x n_dir`` (the sum of its per-step adjoints, accumulated
    during the sweep); any other gets its per-step adjoints, ``size x (n_dir N)`` in forward time
    order. ``r`` is an output's row count, or ``len(rows[name])`` for those ``rows`` names.

    Parameters
    ----------
    step : casadi.Function
        The loop's step, ``(x, ...) -> (x_next, ...)``.
    n_steps : int
    wrt : sequence of str
        Inputs whose adjoints are wanted.
    n_dir : int
        Adjoint directions (seed columns per step).
    constant : sequence of str
        Inputs held constant over the horizon: passed once at the step's size and read by every
        step in place, not repeated per step.
    rows : mapping of str to sequence of int, optional
        Seeded rows per output (see :func:`step_vjp`); leave out the rows the objective does not
        read or the state does not reach (:func:`active_rows`).

    Returns
    -------
    casadi.Function
    """
    unknown = [c for c in constant if c not in step.name_in()[1:]]
    if unknown:
        raise ConfigError(f"constant: {unknown} are not inputs of {step.name()} besides its state")
    if not (isinstance(n_steps, int) and not isinstance(n_steps, bool) and n_steps >= 1):
        raise ConfigError(f"n_steps: expected an integer >= 1, got {n_steps!r}")
    _check_step(step, wrt, n_dir)
    names = step.name_in()
    n_x = step.size1_in(0)
    summed = [w for w in wrt if w in constant]
    per = [w for w in wrt if w not in constant]
    sizes = [step.nnz_in(names.index(w)) for w in summed]
    sweep = _sweep_step(step, wrt, n_dir, rows, summed, sizes)
    # by sweep input: the accumulator, the state, the step's other inputs, the output seeds
    fixed = [True, False] + [step.name_in(i) in constant for i in range(1, step.n_in())] + [False] * (step.n_out() - 1)
    per_step = [not f for f in fixed]
    widths = [0, 1] + [step.size2_in(i) for i in range(1, step.n_in())] + [n_dir] * (step.n_out() - 1)
    x0 = ca.MX.sym("x0", n_x)
    X = ca.MX.sym("X", n_x, n_steps)
    inputs = [ca.MX.sym(step.name_in(i), step.size1_in(i), step.size2_in(i) * (1 if fixed[i + 1] else n_steps))
              for i in range(1, step.n_in())]
    picked = _seed_rows(step, rows)
    seeds = [ca.MX.sym(f"adj_{step.name_out(i)}", len(picked[i - 1]), n_dir * n_steps)
             for i in range(1, step.n_out())]
    per_inputs = inputs + seeds
    # Two unrolled levels of about sqrt(N) steps (chunks of B steps, N / B chunks): each chunk takes
    # its columns of the inputs in forward time order and time is reversed by the order of the calls,
    # so no input is reversed through an index list or repeated per step, and only the chunks' final
    # accumulators are kept (a mapaccum over reversed columns did all of that: 3.3 of the sampled
    # objective's 6.9 M work doubles).
    B = max(1, math.isqrt(n_steps - 1) + 1) if n_steps > 1 else 1
    starts = list(range(0, n_steps, B))
    chunks = {}
    acc = ca.MX.zeros(sweep.size_in(0))
    blocks = [[] for _ in range(sweep.n_out() - 1)]
    for a in reversed(starts):
        b = min(a + B, n_steps)
        if b - a not in chunks:
            chunks[b - a] = _chunk(sweep, b - a, per_step, widths, f"{step.name()}_adjoint_chunk{b - a}")
        x_in = X[:, a - 1:b - 1] if a > 0 else ca.horzcat(x0, X[:, :b - 1])
        args = [acc, x_in] + [v[:, a * widths[i + 2]:b * widths[i + 2]] if per_step[i + 2] else v
                              for i, v in enumerate(per_inputs)]
        acc, *adj = chunks[b - a].call(args)
        for blk, v in zip(blocks, adj):
            blk.insert(0, v)
    lam0, off, sums = acc[:n_x, :], n_x, {}
    for w, n in zip(summed, sizes):
        sums[w] = acc[off:off + n, :]
        off += n
    steps_adj = {w: ca.horzcat(*blk) for w, blk in zip(per, blocks)}
    return ca.Function(f"{step.name()}_horizon_adjoint", [x0, X] + inputs + seeds,
                       [lam0] + [sums[w] if w in sums else steps_adj[w] for w in wrt],
                       ["x0", "X"] + [step.name_in(i) for i in range(1, step.n_in())]
                       + [f"adj_{step.name_out(i)}" for i in range(1, step.n_out())],
                       ["lam0"] + [f"adj_{w}" for w in wrt])
