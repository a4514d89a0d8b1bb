"""Compiled step Functions driven ``n`` times by one C loop: the horizon length as a runtime input.

A horizon written as ``step.mapaccum(n)`` bakes ``n`` into the generated code, so every new
horizon length compiled the closed loop again (33-90 s wall for 3 / 6 / 24 s horizons, issue 28).
Here the library holds the per-step Functions only (CasADi's generated C, one copy of each) and a
short C loop, ``casmm_drive``, that calls one of them ``n`` times with pointers advanced by a
stride per argument; ``n`` is an argument of the call. One library therefore serves every horizon,
batch size and (for a step that reads its reference from a table) every trajectory.

``casmm_drive(which, n, ...)`` applies Function number ``which`` of the library ``n`` times:

* input ``i`` of call ``k`` reads ``arg0[i] + k * astride[i]`` (stride 0: the same numbers every
  call, e.g. the gains; stride = rows: column ``k`` of a column-major table);
* output ``j`` of call ``k`` writes ``res0[j] + k * rstride[j]`` (NULL: not wanted);
* with an accumulator (``acc_in``, ``acc_out``) call ``k > 0`` reads output ``acc_out`` of call
  ``k - 1`` as its input ``acc_in``: kept (``rstride[acc_out] > 0``, what ``mapaccum`` returns) or,
  with stride 0, in two alternating buffers of which the last written is ``res0[acc_out]`` (a
  ``fold``: only the final accumulator).

The same arithmetic as ``mapaccum``/``fold``: each call is the Function's own generated code on the
same numbers, so results are bit-identical (tests/test_steplib.py). The call is made through
``ctypes``, which releases the GIL, so threads run independent calls in parallel
(:class:`~casmm.loop.batch.BatchSimulator`).
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Sequence

import casadi as ca
import numpy as np

from casmm.compiled import compile_keyed_library
from casmm.errors import ConfigError

__all__ = ["StepLibrary", "compile_step_library", "DRIVER_C"]

#: The C loop appended to every step library (``{table}``: the library's Functions in order).
DRIVER_C = r"""
/* casmm.steplib: apply one of this library's Functions n times (the horizon a runtime input). */
typedef int (*casmm_fn_t)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
static const casmm_fn_t casmm_fns[] = {{{table}}};

CASADI_SYMBOL_EXPORT int casmm_drive(int which, long long n, int n_in, int n_out,
    const casadi_real** arg0, const long long* astride, casadi_real** res0, const long long* rstride,
    int acc_in, int acc_out, casadi_real* scratch,
    const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w) {{
  long long k;
  int i, fold;
  casmm_fn_t f;
  casadi_real* bufs[2];
  if (which < 0 || which >= (int)(sizeof(casmm_fns) / sizeof(casmm_fns[0]))) return -1;
  f = casmm_fns[which];
  fold = acc_in >= 0 && rstride[acc_out] == 0;
  if (fold) {{ bufs[0] = res0[acc_out]; bufs[1] = scratch; }}
  for (k = 0; k < n; ++k) {{
    for (i = 0; i < n_in; ++i) arg[i] = arg0[i] ? arg0[i] + k * astride[i] : 0;
    for (i = 0; i < n_out; ++i) res[i] = res0[i] ? res0[i] + k * rstride[i] : 0;
    if (fold) {{
      /* call k writes bufs[(n-1-k) % 2], so the last call (k = n-1) writes res0[acc_out] */
      res[acc_out] = bufs[(n - 1 - k) & 1];
      if (k > 0) arg[acc_in] = bufs[(n - k) & 1];
    }} else if (acc_in >= 0 && k > 0) {{
      arg[acc_in] = res0[acc_out] + (k - 1) * rstride[acc_out];
    }}
    if (f(arg, res, iw, w, 0)) return (int)(k + 1);
  }}
  return 0;
}}
"""

_P = ctypes.c_void_p
_LL = ctypes.c_longlong


def _driver_source(names: Sequence[str]) -> str:
    return DRIVER_C.format(table=", ".join(names))


class StepLibrary:
    """A compiled library of step Functions and its C loop (see the module docstring).

    Parameters
    ----------
    path : pathlib.Path
        The library (from :func:`compile_step_library`).
    names : sequence of str
        Its Functions, in the order of the library's table.

    Attributes
    ----------
    functions : dict of str -> casadi.Function
        Each Function as a ``casadi.external`` (for a single call, or to map in CasADi).
    """

    def __init__(self, path: Path, names: Sequence[str]):
        self.path = Path(path)
        self.names = tuple(names)
        self._lib = ctypes.CDLL(str(self.path))
        self._drive = self._lib.casmm_drive
        self._drive.restype = ctypes.c_int
        self._drive.argtypes = [ctypes.c_int, _LL, ctypes.c_int, ctypes.c_int, _P, _P, _P, _P, ctypes.c_int,
                                ctypes.c_int, _P, _P, _P, _P, _P]
        self.functions = {n: ca.external(n, str(self.path)) for n in self.names}
        self._sizes = {}
        for n, f in self.functions.items():
            self._sizes[n] = ([f.nnz_in(i) for i in range(f.n_in())], [f.nnz_out(i) for i in range(f.n_out())],
                              f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w())

    def sizes(self, name: str) -> tuple[list[int], list[int]]:
        """Numbers per call of each input and each output of Function ``name`` (nonzeros)."""
        return self._sizes[name][0], self._sizes[name][1]

    def drive(self, name: str, n: int, inputs: Sequence, outputs: Sequence, *, acc: tuple[int, int] | None = None,
              fold: bool = False) -> None:
        """Apply Function ``name`` ``n`` times (see the module docstring); results land in ``outputs``.

        Parameters
        ----------
        name : str
            One of :attr:`names`.
        n : int
            Number of calls (>= 1).
        inputs : sequence of (numpy.ndarray, bool)
            Per input: a C-contiguous float64 array and whether it advances per call (``True``: call
            ``k`` reads the ``k``-th block of the input's size; ``False``: every call reads the same
            numbers). Every input is given: the library is compiled without NULL tests of its
            inputs (:func:`casmm.compiled.without_input_tests`).
        outputs : sequence of numpy.ndarray or None
            Per output: a C-contiguous float64 array of ``n`` blocks (or one block for the folded
            accumulator), or None for an output not wanted.
        acc : (int, int), optional
            ``(input index, output index)`` of the accumulator: call ``k > 0`` reads output ``acc[1]``
            of call ``k - 1``.
        fold : bool
            Keep only the final accumulator (its output holds one block).

        Raises
        ------
        ConfigError
            An array of the wrong size or layout.
        RuntimeError
            The generated code reported a failure (the call number is in the message).
        """
        n_in_sz, n_out_sz, sz_arg, sz_res, sz_iw, sz_w = self._sizes[name]
        if not (isinstance(n, (int, np.integer)) and n >= 1):
            raise ConfigError(f"n: expected an integer >= 1 (calls of {name}), got {n!r}")
        if len(inputs) != len(n_in_sz) or len(outputs) != len(n_out_sz):
            raise ConfigError(f"{name}: expected {len(n_in_sz)} inputs and {len(n_out_sz)} outputs, got "
                              f"{len(inputs)} and {len(outputs)}")
        keep = []  # every array whose pointer C holds, alive until the call returns

        def ptr(a, size, blocks, what):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
                raise ConfigError(f"{name} {what}: expected a C-contiguous float64 array")
            if a.size != size * blocks:
                raise ConfigError(f"{name} {what}: expected {size * blocks} numbers ({blocks} x {size}), "
                                  f"got {a.size}")
            keep.append(a)
            return a.ctypes.data

        arg0 = (_P * sz_arg)()
        astride = (_LL * sz_arg)()
        for i, (spec, size) in enumerate(zip(inputs, n_in_sz)):
            if spec is None:
                raise ConfigError(f"{name} input {i}: expected an array (every input is read), got None")
            a, per_call = spec
            blocks = n if per_call and not (acc is not None and i == acc[0]) else 1
            arg0[i] = ptr(a, size, blocks, f"input {i}")
            astride[i] = size if per_call and blocks == n else 0
        res0 = (_P * sz_res)()
        rstride = (_LL * sz_res)()
        for j, (a, size) in enumerate(zip(outputs, n_out_sz)):
            if a is None:
                continue
            folded = fold and acc is not None and j == acc[1]
            res0[j] = ptr(a, size, 1 if folded else n, f"output {j}")
            rstride[j] = 0 if folded else size
        acc_in, acc_out = acc if acc is not None else (-1, -1)
        if acc is not None and res0[acc_out] is None:
            raise ConfigError(f"{name}: the accumulator needs its output array")
        scratch = np.empty(max(n_out_sz[acc_out], 1) if acc is not None else 1)
        arg, res = (_P * sz_arg)(), (_P * sz_res)()
        iw, w = np.empty(max(sz_iw, 1), dtype=np.int64), np.empty(max(sz_w, 1))
        ret = self._drive(self.names.index(name), int(n), len(n_in_sz), len(n_out_sz), arg0, astride, res0,
                          rstride, acc_in, acc_out, scratch.ctypes.data, arg, res, iw.ctypes.data, w.ctypes.data)
        if ret != 0:
            raise RuntimeError(f"{name}: evaluation failed" + (f" at call {ret - 1}" if ret > 0 else ""))


def compile_step_library(key: str, build, *, name: str, names: Sequence[str], flags: tuple[str, ...],
                         cache_dir=None, verbose: bool = False) -> StepLibrary:
    """The :class:`StepLibrary` of ``build()`` (Functions named ``names``), cached under ``key``.

    Parameters
    ----------
    key : str
        Cheap identity of the Functions (:func:`casmm.compiled.compile_keyed_library`); the driver's
        C is part of the key there. The library is compiled without the NULL tests of input loads
        (``inputs_present``: :meth:`StepLibrary.drive` always passes every input).
    build : callable
        ``build() -> list of casadi.Function`` named ``names`` (in that order); called on a miss.
    name : str
        Library name.
    names : sequence of str
        The Functions' names.
    flags : tuple of str
        Compiler flags.
    """

    def checked():
        fs = list(build())
        got = [f.name() for f in fs]
        if got != list(names):
            raise TypeError(f"build: expected Functions named {list(names)}, got {got}")
        return fs

    path = compile_keyed_library(key, checked, name=name, extra_source=_driver_source(names), flags=flags,
                                 cache_dir=cache_dir, inputs_present=True, verbose=verbose)
    return StepLibrary(path, names)
