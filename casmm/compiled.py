"""Compiled-C backend: any ``casadi.Function`` as a cached shared library.

:func:`compile_function` generates C for a Function with CasADi's code
generator, compiles it with the system C compiler into a shared library and
loads it back with ``casadi.external``. The result is a ``casadi.Function``
with the same name, inputs, outputs, names and sparsity as the original, so
callers switch backends without changing a call site.

Cache
-----
Compiling costs ~0.2-2 s (the closed-loop horizon: ~1 s at -O1), so libraries
are kept on disk::

    <cache_dir>/<sha256>/lib<name>.so          the library that is loaded
    <cache_dir>/<sha256>/lib<name>.so.sha256   its size and sha256, written when it was built
    <cache_dir>/<sha256>/<name>.c              its source, kept for inspection
    <cache_dir>/<sha256>/.lock                 serializes compilers of this entry

The hash covers the *expression*, not the Python object: it is taken over
the generated C source (exactly the text that is compiled) together with
everything else that changes the binary: compiler, flags, CasADi version and
platform. The same expression built twice therefore hits the same entry, in
any process. The C source rather than ``f.serialize()`` is hashed because it
is deterministic and much smaller for long maps: for the closed-loop
``mapaccum`` over 12,000 steps it is 0.2 MB in 18 ms against 28 MB in
0.3 s, which is the whole cost of a cache hit.

Concurrency
-----------
Two processes (pytest-xdist workers, two ``make reproduce``) may ask for the
same entry at once. Each entry has an ``fcntl.flock`` lock file; the first
process compiles while the others wait and then load its result. Compilation
happens in a private temporary folder inside ``cache_dir`` and the library
is moved into place with ``os.replace`` *after* the source and its integrity
record, so an entry whose ``.so`` exists is complete.

Integrity
---------
``dlopen`` maps a library without reading it: a truncated or partly zeroed
``.so`` (a full disk, a copy cut short, a bad block) loads and then kills the
process with SIGBUS or SIGSEGV when a damaged page is first touched, which no
Python code can catch. So the size and sha256 of every library are stored
next to it when it is built (``lib<name>.so.sha256``, published before the
library) and checked *before* every load (~4 ms for the largest, 2.5 MB
library). A library whose record is missing (an entry of an older casmm) is
rebuilt quietly; one that does not match its record, does not load or does
not match ``f`` (foreign architecture, another interface) is rebuilt with a
one-line :class:`DamagedCacheWarning` naming the file; none is ever used.

A compile killed midway leaves its private ``.tmp-*`` folder behind. Each such
folder records its owner (host and pid); the first use of a cache folder in a
process, and every build, removes the ones whose owner is gone (same host) or
that are older than an hour (:data:`STALE_TMP_S`; no compile takes that long).

Cheap keys
----------
Hashing the C source means a hit still builds the Function. :func:`compile_keyed` keys an entry
on a caller's string instead (e.g. :func:`function_key` of the per-step Function a large map or
gradient is made of, plus everything else it depends on) and calls the builder only on a miss.
Its entries keep the integrity record and add ``lib<name>.so.iface`` (names and sparsity of
every input and output, published before the library), checked against the loaded library in
place of comparing with the Function.

Flags such as ``-march=native`` make a library specific to the build host's CPU; their keys
also cover the CPU model and feature flags (``/proc/cpuinfo``), so hosts sharing a cache folder
(Dask workers on NFS) never load one another's.

Derivatives
-----------
A loaded library knows only what was compiled into it. With
``with_derivatives=True`` the library also holds ``fwd1_<name>``
(``f.forward(1)``) and ``adj1_<name>`` (``f.reverse(1)``), which
``casadi.external`` finds by name, so CasADi's AD (``jacobian``,
``gradient``, ``forward``, ``reverse``) works through the compiled Function;
Jacobians are assembled from these directional derivatives. Only first
derivatives are compiled. For Functions with a small Jacobian the exact
Jacobian sparsity is compiled in too (``CodeGenerator.add(f, True)``), so
CasADi colors it instead of assuming it dense.

``f.jacobian()`` itself is deliberately not compiled: for an MX Function
such as a mapaccum CasADi emits it unrolled (3 MB of C and 17 s of gcc for
40 RK4 steps), while fwd1/adj1 stay loops.

Without the compiled pattern CasADi treats every Jacobian block of an
External as dense and materializes it during sparsity propagation. For a
long ``mapaccum`` (12,000 steps: 120,000 outputs x 60,000 inputs) that is
tens of GB, so :func:`compile_function` refuses such Functions up front.
Compile the per-step Function instead and map it in CasADi, which keeps the
compiled speed and lets AD see the step structure::

    step_c = compile_function(step, with_derivatives=True)
    sim = step_c.mapaccum("sim", 12000, [0], [0])
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import platform
import re
import shlex
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import casadi as ca
from casmm.errors import CompileError
from casmm.store import cache_dir

__all__ = ["EXACT_FLAGS", "compile_function", "compile_keyed", "compile_keyed_library", "without_input_tests", "longest_function_lines",
           "EXACT_FLAGS_LARGE", "LARGE_FUNCTION_LINES", "function_key", "compiler_available", "default_cache_dir", "CompileError", "DamagedCacheWarning",
           "STALE_TMP_S"]

logger = logging.getLogger(__name__)

#: The fastest compiler flags that keep every floating-point operation's rounding: -O3 with the
#: host's vector instructions (-march=native; such libraries are keyed on the CPU below), no fused
#: multiply-adds (-ffp-contract=off) and no fast-math, so results are bit-identical to -O1
#: (tested on the paper's closed loop); -fno-semantic-interposition lets gcc inline and call the
#: library's exported functions directly under -fPIC. -fno-math-errno -fno-trapping-math (value-neutral,
#: the batched run 0.79 -> 0.77 of 0.4's CPU per run, within noise) were tried and dropped: with them
#: gcc took 181 s even at -O1 on an 82,000-line generated function (11.6 s without). The simulator's compiled runs and
#: BatchSimulator use them (docs/simulation.md, "Batched runs and speed").
EXACT_FLAGS: tuple[str, ...] = ("-O3", "-march=native", "-ffp-contract=off", "-fno-semantic-interposition")

#: :data:`EXACT_FLAGS` at -O1: the same value-neutral options (no contraction, no fast-math), so the
#: same numbers, for generated code whose functions are too long for -O2/-O3 to be worth it: an
#: 82,000-line function (an unrolled adjoint chunk of the sampled objective) took 169 s of gcc at
#: -O2 and 11.6 s at -O1 (2026-12-24, this machine).
EXACT_FLAGS_LARGE: tuple[str, ...] = ("-O1", "-march=native", "-ffp-contract=off")

#: A generated C function longer than this many lines makes :func:`compile_function` use its
#: ``large_flags`` (the closed-loop stage is ~1,600 lines; the sampled gradients 14,000-82,000).
LARGE_FUNCTION_LINES = 10_000

#: Compilers tried, in order, when neither ``compiler=`` nor ``$CC`` is given.
DEFAULT_COMPILERS = ("cc", "gcc", "clang")

# Bump when the layout or the generated content changes, so old entries are
# not mistaken for new ones.
_KEY_VERSION = "casmm-compiled-1"

# The exact Jacobian sparsity is compiled in when the dense Jacobian has at
# most this many entries; the pattern is a C array with one integer per
# nonzero, so beyond this it costs more compile time than it saves.
_JAC_SPARSITY_MAX = 100_000

# Without a compiled pattern, CasADi's sparsity propagation through an
# External builds each Jacobian block as a dense pattern (8 bytes per
# entry). Beyond this many entries (~160 MB) AD would exhaust memory, so it
# is refused.
_DENSE_JAC_MAX = 20_000_000

# Compiler output beyond this many lines is elided in CompileError.
_STDERR_LINES = 40

#: A ``.tmp-*`` build folder older than this (s) is an orphan even if its owner is unknown: the
#: longest compile casmm makes (the closed-loop horizon at -O1) takes seconds, not an hour.
STALE_TMP_S = 3600.0

# Suffix of the integrity record next to each library: "<sha256 hex> <size in bytes>\n".
_RECORD_SUFFIX = ".sha256"

# Cache folders already swept for orphan build folders in this process.
_swept: set[str] = set()


class DamagedCacheWarning(RuntimeWarning):
    """A cached library did not match its stored size/sha256 or did not load; it is rebuilt."""


def default_cache_dir() -> Path:
    """Folder for compiled libraries: ``casmm.store.cache_dir("compiled")``.

    That is ``$CASMM_CACHE_DIR/compiled`` if the variable is set, else ``compiled`` in the per-user
    cache folder (``platformdirs.user_cache_dir("casmm")``); the one place every casmm cache lives.
    """
    return cache_dir("compiled")


def _compiler_specs(compiler: str | None) -> tuple[list[str], str]:
    """Compiler command lines to try, and where they came from (for messages)."""
    if compiler is not None:
        if not isinstance(compiler, str) or not compiler.strip():
            raise TypeError(f"compiler: expected a command such as 'gcc' or None, got {compiler!r}")
        return [compiler], "compiler="
    env = os.environ.get("CC", "").strip()
    if env:
        # An explicit $CC is the user's choice; silently using another
        # compiler would hide a broken setup.
        return [env], "$CC"
    return list(DEFAULT_COMPILERS), "default"


def _find_compiler(compiler: str | None) -> list[str] | None:
    """The first available compiler as an argv prefix with an absolute path, or None."""
    specs, _ = _compiler_specs(compiler)
    for spec in specs:
        argv = shlex.split(spec)  # $CC may carry a wrapper or options ("ccache gcc")
        path = shutil.which(argv[0]) if argv else None
        if path:
            return [os.path.realpath(path), *argv[1:]]
    return None


def compiler_available(compiler: str | None = None) -> bool:
    """Whether :func:`compile_function` can find a C compiler.

    Parameters
    ----------
    compiler : str, optional
        Command to check, e.g. ``"gcc"``; default ``$CC`` or ``cc``/``gcc``/``clang``.
    """
    return _find_compiler(compiler) is not None


def _require_compiler(compiler: str | None) -> list[str]:
    found = _find_compiler(compiler)
    if found is None:
        specs, origin = _compiler_specs(compiler)
        tried = ", ".join(repr(s) for s in specs)
        hint = {"compiler=": "pass compiler= a compiler on PATH",
                "$CC": "fix $CC or unset it to use cc/gcc/clang",
                "default": "install one (e.g. gcc) or set $CC"}[origin]
        raise CompileError(f"no C compiler found (tried {tried} from {origin}); {hint}. "
                           f"The VM backend (the casadi.Function itself) works without one.")
    return found


def _check_flags(flags) -> tuple[str, ...]:
    if isinstance(flags, str):
        # a bare string would be iterated character by character
        raise TypeError(f"flags: expected a tuple of strings such as ('-O2',), got the string {flags!r}")
    try:
        out = tuple(flags)
    except TypeError:
        raise TypeError(f"flags: expected a tuple of strings such as ('-O2',), got {flags!r}") from None
    for flag in out:
        if not isinstance(flag, str) or not flag or "\0" in flag:
            raise TypeError(f"flags: every flag must be a non-empty string, got {flag!r} in {out!r}")
    return out


def _derivative_plan(f: ca.Function, with_derivatives: bool) -> tuple[list[ca.Function], bool]:
    """Derivative Functions to compile next to ``f``, and whether to add its Jacobian sparsity."""
    if not with_derivatives:
        return [], False
    n_in = sum(f.nnz_in(i) for i in range(f.n_in()))
    n_out = sum(f.nnz_out(i) for i in range(f.n_out()))
    dense = n_in * n_out
    if dense > _DENSE_JAC_MAX:
        raise ValueError(
            f"with_derivatives: Function {f.name()!r} has {n_out} output and {n_in} input nonzeros; "
            f"CasADi would treat its compiled Jacobian as dense ({dense:.2g} entries, "
            f"~{dense * 8 / 1e9:.1f} GB) during AD. Expected a Function with at most "
            f"{_DENSE_JAC_MAX:.0e} Jacobian entries: compile the per-step Function and map it in "
            f"CasADi, e.g. compile_function(step, with_derivatives=True).mapaccum(...)")
    return [f.forward(1), f.reverse(1)], dense <= _JAC_SPARSITY_MAX


def _generator(f: ca.Function, derivs: list[ca.Function], jac_sparsity: bool) -> ca.CodeGenerator:
    # The file is named after f, like f.generate(): CasADi prefixes internal
    # symbols with this name, and External looks up f's symbols by f.name().
    cg = ca.CodeGenerator(f"{f.name()}.c", {})
    cg.add(f, jac_sparsity)  # True adds jac_<name>_sparsity_*, read by casadi.external
    for g in derivs:
        cg.add(g)
    return cg


def _c_source(f: ca.Function, derivs: list[ca.Function], jac_sparsity: bool) -> str:
    """The C file for ``f`` and its derivatives, as ``CodeGenerator.generate`` would write it."""
    try:
        body = _generator(f, derivs, jac_sparsity).dump()
    except RuntimeError as exc:
        raise CompileError(f"CasADi could not generate C for Function {f.name()!r}: {exc}") from None
    # generate() adds these C-linkage guards around dump(); without them a
    # C++ compiler in $CC would mangle the symbols casadi.external looks up.
    return ("/* Generated by CasADi via casmm.compiled. */\n"
            "#ifdef __cplusplus\nextern \"C\" {\n#endif\n\n" + body
            + "#ifdef __cplusplus\n} /* extern \"C\" */\n#endif\n")


def _cpu_identity() -> str:
    """The CPU model and feature flags (Linux ``/proc/cpuinfo``), or ``platform.processor()``.

    Part of the key when a flag targets the build machine (``-march=native``, ``-mtune=native``):
    such a library may use instructions another host lacks (SIGILL), so hosts sharing a cache
    folder (e.g. Dask workers on NFS) must not share it unless their CPUs agree.
    """
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    keep = [ln for ln in text.splitlines() if ln.split(":")[0].strip() in ("model name", "flags", "Features")]
    return "\n".join(sorted(set(keep)))


def _cache_key(source: str, cc: list[str], flags: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    # only for host-specific flags, so every other entry keeps its key
    cpu = (_cpu_identity(),) if any("native" in f for f in flags) else ()
    for part in (_KEY_VERSION, ca.__version__, sys.platform, platform.machine(), shlex.join(cc),
                 shlex.join(flags), *cpu, source):
        h.update(part.encode())
        h.update(b"\0")  # separator: no two part lists hash alike
    return h.hexdigest()


def _matches(g: ca.Function, f: ca.Function) -> bool:
    """Whether a loaded library has f's interface (guards against foreign or stale files)."""
    if (g.name(), g.n_in(), g.n_out()) != (f.name(), f.n_in(), f.n_out()):
        return False
    return (all(g.name_in(i) == f.name_in(i) and g.sparsity_in(i) == f.sparsity_in(i)
                for i in range(f.n_in()))
            and all(g.name_out(i) == f.name_out(i) and g.sparsity_out(i) == f.sparsity_out(i)
                    for i in range(f.n_out())))


def _load(f: ca.Function, so_path: Path) -> ca.Function | None:
    """The External in ``so_path``, or None if the file is unusable.

    Call only on a library that passed :func:`_check_integrity`: a damaged one may load and
    crash later.
    """
    try:
        g = ca.external(f.name(), str(so_path))
    except RuntimeError:
        return None
    return g if _matches(g, f) else None


def _record_path(so_path: Path) -> Path:
    return so_path.with_name(so_path.name + _RECORD_SUFFIX)


def _file_digest(path: Path) -> tuple[int, str]:
    """(size in bytes, sha256 hex) of the file at ``path``."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def _check_integrity(so_path: Path) -> str | None:
    """None if ``so_path`` has the size and sha256 of its record, else why not.

    The reason starts with ``"no integrity record"`` when the record is missing (an entry of an
    older casmm, rebuilt quietly); every other reason means the entry is damaged.
    """
    try:
        recorded = _record_path(so_path).read_text().split()
    except FileNotFoundError:
        return "no integrity record"
    except (OSError, UnicodeDecodeError) as exc:
        return f"integrity record unreadable ({exc})"
    if len(recorded) != 2 or not recorded[1].isdigit():
        return "integrity record malformed"
    want_sha, want_size = recorded[0], int(recorded[1])
    try:
        if so_path.stat().st_size != want_size:  # cheap test first: a truncated copy
            return f"size {so_path.stat().st_size} B, recorded {want_size} B"
        size, sha = _file_digest(so_path)
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    if (size, sha) != (want_size, want_sha):
        return "sha256 differs from the recorded one"
    return None


def _load_checked(f: ca.Function, so_path: Path) -> tuple[ca.Function | None, str | None]:
    """(External, None) for an intact, loadable library, else (None, why it is not used)."""
    reason = _check_integrity(so_path)
    if reason is not None:
        return None, reason
    g = _load(f, so_path)
    return (g, None) if g is not None else (None, f"does not load as Function {f.name()!r}")


def _owner_gone(folder: Path) -> bool:
    """Whether the process that made the build folder ran on this host and has exited."""
    try:
        host, pid = (folder / "owner").read_text().split()
        pid = int(pid)
    except (OSError, ValueError, UnicodeDecodeError):
        return False  # unknown owner: only the age rule applies
    if host != socket.gethostname() or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False  # e.g. EPERM: the process exists under another user
    return False


def _sweep_temps(cache_dir: Path, verbose: bool) -> None:
    """Remove orphan ``.tmp-*`` build folders: owner gone, or older than :data:`STALE_TMP_S`."""
    try:
        folders = [p for p in cache_dir.iterdir() if p.name.startswith(".tmp-") and p.is_dir()]
    except OSError:
        return  # no cache folder yet, or unreadable: the build reports that
    now = time.time()
    for p in folders:
        try:
            age = now - p.stat().st_mtime
        except OSError:
            continue  # removed meanwhile by its owner
        if age > STALE_TMP_S or _owner_gone(p):
            _say(verbose, f"removing orphan build folder {p}")
            shutil.rmtree(p, ignore_errors=True)


def _trim(text: str) -> str:
    lines = text.strip().splitlines()
    if len(lines) > _STDERR_LINES:
        lines = lines[:_STDERR_LINES] + [f"... ({len(lines) - _STDERR_LINES} more lines)"]
    return "\n".join(lines)


def _run_compiler(cmd: list[str]) -> None:
    """Run ``cmd``; raise CompileError with its trimmed stderr on failure."""
    try:
        proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True)
    except OSError as exc:
        raise CompileError(f"could not run the C compiler ({exc.strerror}): {shlex.join(cmd)}",
                           command=cmd) from None
    if proc.returncode != 0:
        err = _trim(proc.stderr or proc.stdout)
        raise CompileError(f"C compiler failed (exit status {proc.returncode}): {shlex.join(cmd)}\n{err}",
                           command=cmd, stderr=err)


def _fsync(path: Path) -> None:
    # The rename that publishes a file must not reach the disk before its
    # data, or a crash could leave a complete-looking empty library.
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _not_writable(folder: Path, exc: OSError) -> CompileError:
    return CompileError(f"cache_dir {folder}: folder is not writable ({exc.strerror or exc}); "
                        f"pass cache_dir= a writable folder or set $CASMM_CACHE_DIR")


def _say(verbose: bool, msg: str) -> None:
    # the cache's bookkeeping is DEBUG (``casmm -v``); verbose= keeps its own stderr lines (public API)
    logger.debug(msg)
    if verbose:
        print(f"casmm.compiled: {msg}", file=sys.stderr)


#: C characters gcc compiles per second at -O2/-O3 and at -O0/-O1 on the machines casmm was measured on
#: (the closed-loop step library: 62 kB in 1.7 s at -O3; casmm 0.4's 232 kB horizon in 4.7 s).
_COMPILE_RATE = {"optimised": 35e3, "quick": 100e3}


def compile_estimate(n_chars: int, flags: tuple[str, ...]) -> float:
    """Rough wall time (s) of compiling ``n_chars`` of generated C with ``flags`` (for the message only)."""
    quick = not any(f in ("-O2", "-O3", "-Ofast") for f in flags)
    return n_chars / _COMPILE_RATE["quick" if quick else "optimised"]


def _build(name: str, source: str, cc: list[str], flags: tuple[str, ...], cache_dir: Path, entry: Path,
           verbose: bool, extra: dict[str, str] | None = None) -> None:
    """Compile into a private folder, then publish ``.c``, the integrity record, ``extra`` files
    (name -> text) and finally ``.so``."""
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{entry.name[:12]}-", dir=cache_dir))
        # who owns the folder, so a later process can tell an orphan from a compile in progress
        (tmp / "owner").write_text(f"{socket.gethostname()} {os.getpid()}\n")
    except OSError as exc:
        raise _not_writable(cache_dir, exc) from None
    try:
        c_path = tmp / f"{name}.c"
        c_path.write_text(source)  # the hashed text itself, so key and binary cannot drift apart
        t0 = time.perf_counter()
        so_tmp = tmp / f"lib{name}.so"
        cmd = [*cc, "-shared", "-fPIC", *flags, "-o", str(so_tmp), str(c_path), "-lm"]
        _say(verbose, f"compiling {name!r}: {shlex.join(cmd)}")
        estimate = compile_estimate(len(source), flags)
        if estimate > 1.0:
            # the one line a user sees before a wait (the casmm command line shows INFO on stderr)
            logger.info("compiling %s: %.0f kB of C with %s, about %.0f s (once: cached in %s)", name,
                        len(source) / 1e3, " ".join(flags), estimate, cache_dir)
        _run_compiler(cmd)
        _fsync(so_tmp)
        size, sha = _file_digest(so_tmp)
        record_tmp = tmp / f"lib{name}.so{_RECORD_SUFFIX}"
        record_tmp.write_text(f"{sha} {size}\n")
        _fsync(record_tmp)
        elapsed = time.perf_counter() - t0
        _say(verbose, f"compiled in {elapsed:.2f} s ({size} B, sha256 {sha[:12]})")
        if estimate > 1.0:
            logger.info("compiled %s in %.1f s", name, elapsed)
        so_path = entry / f"lib{name}.so"
        os.replace(c_path, entry / f"{name}.c")
        os.replace(record_tmp, _record_path(so_path))  # before the library: a present .so has its record
        for fname, text in (extra or {}).items():
            (tmp / fname).write_text(text)
            _fsync(tmp / fname)
            os.replace(tmp / fname, entry / fname)
        os.replace(so_tmp, so_path)  # last: its presence marks a complete entry
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def compile_function(f: ca.Function, *, flags: tuple[str, ...] = ("-O1",), cache_dir: str | Path | None = None,
                     compiler: str | None = None, with_derivatives: bool = False,
                     verbose: bool = False, large_flags: tuple[str, ...] | None = None) -> ca.Function:
    """Compile ``f`` to C and return it as a ``casadi.Function`` (cached on disk).

    Parameters
    ----------
    f : casadi.Function
        Any Function CasADi can generate C for (SX, MX, map, mapaccum, ...).
    flags : tuple of str
        Extra compiler flags, e.g. ``("-O2",)``; ``-shared -fPIC`` and ``-lm``
        are always added.
    cache_dir : str or Path, optional
        Cache folder; default :func:`default_cache_dir`.
    compiler : str, optional
        Compiler command, e.g. ``"gcc"`` or ``"ccache gcc"``; default ``$CC``,
        else the first of ``cc``, ``gcc``, ``clang`` on PATH.
    with_derivatives : bool
        Also compile the first-derivative Functions so CasADi AD works through
        the result (see module docstring).
    verbose : bool
        Report cache hits, the compiler command and timings on stderr.
    large_flags : tuple of str, optional
        Flags used instead of ``flags`` when one generated C function is longer than
        :data:`LARGE_FUNCTION_LINES` lines (e.g. :data:`EXACT_FLAGS_LARGE`): gcc's -O2/-O3 passes
        grow superlinearly with a function's size.

    Returns
    -------
    casadi.Function
        An External with ``f``'s name, inputs, outputs, names and sparsity.

    Raises
    ------
    CompileError
        No compiler, unwritable cache folder, or code generation/compilation
        failed. The message says which; ``f`` itself still works.
    TypeError
        ``f``, ``flags`` or ``compiler`` is not of the documented type.
    ValueError
        ``with_derivatives=True`` for a Function whose Jacobian is too large to
        differentiate through as a compiled block.
    """
    if not isinstance(f, ca.Function) or f.is_null():
        raise TypeError(f"f: expected a casadi.Function, got {type(f).__name__}")
    flags = _check_flags(flags)
    derivs, jac_sparsity = _derivative_plan(f, bool(with_derivatives))
    cc = _require_compiler(compiler)
    cache_dir = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    source = _c_source(f, derivs, jac_sparsity)
    if large_flags is not None and longest_function_lines(source) > LARGE_FUNCTION_LINES:
        flags = _check_flags(large_flags)
    key = _cache_key(source, cc, flags)
    entry = cache_dir / key
    so_path = entry / f"lib{f.name()}.so"

    return _cached(entry, so_path, lambda: _load_checked(f, so_path),
                   lambda: _build(f.name(), source, cc, flags, cache_dir, entry, verbose), cache_dir, cc, flags,
                   verbose)


def _cached(entry: Path, so_path: Path, load, produce, cache_dir: Path, cc: list[str], flags: tuple[str, ...],
            verbose: bool, hit: str = "cache hit") -> ca.Function:
    """The one cache protocol of :func:`compile_function` and :func:`compile_keyed`.

    ``load() -> (Function | None, reason)`` loads ``so_path`` if it passes its checks;
    ``produce()`` builds and publishes it (called under the entry's lock, only on a miss).
    """
    if str(cache_dir) not in _swept:
        _swept.add(str(cache_dir))
        _sweep_temps(cache_dir, verbose)

    # Fast path without the lock: a present .so was published complete, and is loaded only if it
    # still has the size and sha256 recorded when it was built.
    if so_path.is_file():
        g, _ = load()
        if g is not None:
            _say(verbose, f"{hit} {so_path}")
            return g

    try:
        entry.mkdir(parents=True, exist_ok=True)
        lock = open(entry / ".lock", "a")
    except OSError as exc:
        raise _not_writable(cache_dir, exc) from None
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX)
        except OSError:
            # Filesystem without flock (some NFS): still correct, because the
            # library is published by an atomic rename; at worst two
            # processes compile the same entry.
            _say(verbose, f"no file locking in {cache_dir}; compiling unlocked")
        if so_path.is_file():
            # checked again under the lock: another process may have rebuilt it meanwhile
            g, reason = load()
            if g is not None:
                _say(verbose, f"compiled by another process: {so_path}")
                return g
            if reason.startswith("no integrity record"):
                _say(verbose, f"rebuilding cache entry without integrity record {so_path}")
            else:
                # stacklevel 3: the caller of compile_function / compile_keyed
                warnings.warn(f"casmm.compiled: damaged cache entry {so_path} ({reason}); rebuilding it",
                              DamagedCacheWarning, stacklevel=3)
            so_path.unlink()
        _sweep_temps(cache_dir, verbose)
        produce()
    g, reason = load()
    if g is None:
        raise CompileError(f"compiled library {so_path} {reason} "
                           f"(compiler {shlex.join(cc)}, flags {shlex.join(flags)})")
    return g


# Suffix of the interface record of a keyed entry (compile_keyed): the names and sparsity of
# every input and output, checked against the loaded library in place of the Function itself.
_IFACE_SUFFIX = ".iface"


def _interface(f: ca.Function) -> str:
    """Names and sparsity patterns of ``f``'s inputs and outputs as one text (order kept)."""
    lines = [f"{f.name()} {f.n_in()} {f.n_out()}"]
    for kind, n, name, sp in (("in", f.n_in(), f.name_in, f.sparsity_in), ("out", f.n_out(), f.name_out,
                                                                          f.sparsity_out)):
        for i in range(n):
            pat = sp(i)
            pattern = hashlib.sha256(repr((list(pat.colind()), list(pat.row()))).encode()).hexdigest()[:16]
            lines.append(f"{kind} {name(i)} {pat.size1()}x{pat.size2()} nnz={pat.nnz()} {pattern}")
    return "\n".join(lines) + "\n"


def _load_keyed(name: str, so_path: Path) -> tuple[ca.Function | None, str | None]:
    """(External, None) for an intact library whose interface is the recorded one, else (None, why not)."""
    reason = _check_integrity(so_path)
    if reason is not None:
        return None, reason
    try:
        want = so_path.with_name(so_path.name + _IFACE_SUFFIX).read_text()
    except (OSError, UnicodeDecodeError):
        return None, "no integrity record of its interface"
    try:
        g = ca.external(name, str(so_path))
    except RuntimeError:
        return None, f"does not load as Function {name!r}"
    return (g, None) if _interface(g) == want else (None, "interface differs from its record")


def _keyed_arguments(key, name, flags, compiler, cache_dir) -> tuple[tuple[str, ...], list[str], Path]:
    """The checked ``flags``, the compiler and the cache folder of a caller-keyed entry."""
    if not isinstance(key, str) or not key:
        raise TypeError(f"key: expected a non-empty string, got {key!r}")
    if not isinstance(name, str) or not name.isidentifier():
        raise TypeError(f"name: expected a C identifier, got {name!r}")
    flags = _check_flags(flags)
    cc = _require_compiler(compiler)
    return flags, cc, Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()


def compile_keyed(key: str, build, *, name: str, flags: tuple[str, ...] = ("-O1",),
                  cache_dir: str | Path | None = None, compiler: str | None = None,
                  with_derivatives: bool = False, verbose: bool = False) -> ca.Function:
    """:func:`compile_function` of ``build()``, cached under a caller's cheap ``key``.

    :func:`compile_function` hashes the generated C, so even a cache hit must build the
    Function first; for a Function whose symbolic construction is the expensive part (the tune
    objective's reverse-mode gradient through 12,000 steps: seconds) that is most of the cost.
    Here a hit loads the library without calling ``build``. The key is the caller's promise that
    equal keys mean equal Functions: it must cover everything the Function depends on (e.g. the
    C source of the per-step Function it maps, every constant, and a digest of the code that
    assembles it, :func:`casmm.store.source_digest`). Compiler, flags, CasADi version and
    platform are added here, as in :func:`compile_function`.

    The entry keeps the same integrity checks (size and sha256 of the library, checked before
    every load) and, in place of comparing with ``f``, a record of the interface (names and
    sparsity of every input and output, ``lib<name>.so.iface``, published before the library)
    that the loaded library must match; a mismatch or damage rebuilds the entry (with a
    :class:`DamagedCacheWarning`), as does a missing record.

    Parameters
    ----------
    key : str
        Cheap identity of the Function (any text; hashed).
    build : callable
        ``build() -> casadi.Function`` named ``name``; called only on a miss.
    name : str
        The Function's name (the library's symbol prefix).
    flags, cache_dir, compiler, with_derivatives, verbose
        As in :func:`compile_function`.
    """
    flags, cc, cache_dir = _keyed_arguments(key, name, flags, compiler, cache_dir)
    entry = cache_dir / _cache_key(f"keyed\0{name}\0{bool(with_derivatives)}\0{key}", cc, flags)
    so_path = entry / f"lib{name}.so"

    def produce():
        f = build()
        if not isinstance(f, ca.Function) or f.is_null() or f.name() != name:
            raise TypeError(f"build: expected a casadi.Function named {name!r}, got "
                            f"{f.name() if isinstance(f, ca.Function) else type(f).__name__!r}")
        derivs, jac_sparsity = _derivative_plan(f, bool(with_derivatives))
        _build(name, _c_source(f, derivs, jac_sparsity), cc, flags, cache_dir, entry, verbose,
               extra={so_path.name + _IFACE_SUFFIX: _interface(f)})

    return _cached(entry, so_path, lambda: _load_keyed(name, so_path), produce, cache_dir, cc, flags, verbose,
                   hit="cache hit (keyed)")


def function_key(f: ca.Function) -> str:
    """sha256 of the C source CasADi generates for ``f``: the identity :func:`compile_function` uses.

    For a small Function (a closed-loop step: ~8 ms) this is the cheap part of a key for
    :func:`compile_keyed` of a large Function built from it (its ``mapaccum``, a gradient).
    """
    return hashlib.sha256(_c_source(f, [], False).encode()).hexdigest()


# an input load as CasADi generates it, and an input pointer set to NULL for a call it makes
_INPUT_LOAD = re.compile(r"\barg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")
_NULL_INPUT = re.compile(r"\barg\d*\[\d+\]\s*=\s*0\s*;")


def longest_function_lines(source: str) -> int:
    """Lines of the longest top-level C function in ``source`` (CasADi writes each as ``static int
    casadi_fN(...) {`` ... ``}`` at column 0)."""
    longest, start = 0, None
    for i, line in enumerate(source.splitlines()):
        if start is None and line.endswith("{") and line[:1].isalpha() and "(" in line:
            start = i
        elif start is not None and line == "}":
            longest, start = max(longest, i - start), None
    return longest


def without_input_tests(source: str) -> str:
    """``source`` with every ``arg[i]? arg[i][j] : 0`` input load written ``arg[i][j]``.

    Valid only when no caller passes a NULL input (see :func:`compile_keyed_library`'s
    ``inputs_present``); returned unchanged when the generated code itself passes one to a call.
    """
    if _NULL_INPUT.search(source):
        return source
    return _INPUT_LOAD.sub(r"arg[\1][\2]", source)


def compile_keyed_library(key: str, build, *, name: str, extra_source: str = "", flags: tuple[str, ...] = ("-O1",),
                          cache_dir: str | Path | None = None, compiler: str | None = None,
                          inputs_present: bool = False, verbose: bool = False) -> Path:
    """Several Functions and a caller's C code as one cached shared library; returns its checked path.

    The library of :func:`compile_keyed` for Functions that are driven from C rather than called
    one at a time through CasADi: ``build() -> list of casadi.Function`` (generated into one C
    file, each under its own name) and ``extra_source`` (C appended to it, e.g. a loop that calls
    them: :mod:`casmm.steplib`). The cache protocol is the one of :func:`compile_keyed`: a hit does
    not call ``build``; the size and sha256 of the library and the interface of every Function
    (``lib<name>.so.iface``) are checked before the path is returned, and a damaged or foreign
    entry is rebuilt with a :class:`DamagedCacheWarning`.

    Parameters
    ----------
    key : str
        Cheap identity of the Functions and of ``extra_source`` (hashed with both's meaning: the
        caller must cover what they depend on; ``extra_source`` itself is added to the key here).
    build : callable
        ``build() -> list of casadi.Function``; called only on a miss.
    name : str
        The library's name (``lib<name>.so``, a C identifier).
    extra_source : str
        C code appended to the generated file (it may call the Functions by name).
    inputs_present : bool
        The caller promises that every input of every Function is given at every call (never a
        NULL pointer, as :mod:`casmm.steplib`'s loop guarantees). CasADi guards each input load
        with a NULL test (``arg[i] ? arg[i][j] : 0``); that branch makes each loaded angle a
        phi node, and gcc then does not pair ``sin`` and ``cos`` of it into one ``sincos``. With
        the promise the tests are removed (:func:`without_input_tests`), unless a call inside the
        generated code passes a NULL input itself, in which case the source is kept as generated.
        The arithmetic is unchanged (glibc's ``sincos`` is its ``sin`` and ``cos``; tested).
    flags, cache_dir, compiler, verbose
        As in :func:`compile_function`.

    Returns
    -------
    pathlib.Path
        The library, intact and with the recorded interface; load it with ``ctypes`` or
        ``casadi.external(function_name, path)``.
    """
    flags, cc, cache_dir = _keyed_arguments(key, name, flags, compiler, cache_dir)
    source_key = hashlib.sha256(extra_source.encode()).hexdigest()
    entry = cache_dir / _cache_key(f"library\0{name}\0{source_key}\0{bool(inputs_present)}\0{key}", cc, flags)
    so_path = entry / f"lib{name}.so"
    iface_path = so_path.with_name(so_path.name + _IFACE_SUFFIX)

    def produce():
        fs = list(build())
        if not fs or not all(isinstance(f, ca.Function) and not f.is_null() for f in fs):
            raise TypeError(f"build: expected a non-empty list of casadi.Function, got {fs!r}")
        cg = ca.CodeGenerator(f"{name}.c", {})
        for f in fs:
            cg.add(f)
        try:
            body = cg.dump()
        except RuntimeError as exc:
            raise CompileError(f"CasADi could not generate C for library {name!r}: {exc}") from None
        if inputs_present:
            body = without_input_tests(body)
        source = ("/* Generated by CasADi via casmm.compiled (library). */\n"
                  "#ifdef __cplusplus\nextern \"C\" {\n#endif\n\n" + body + "\n" + extra_source
                  + "\n#ifdef __cplusplus\n} /* extern \"C\" */\n#endif\n")
        iface = "".join(_interface(f) for f in fs)
        _build(name, source, cc, flags, cache_dir, entry, verbose, extra={iface_path.name: iface})

    def load():
        reason = _check_integrity(so_path)
        if reason is not None:
            return None, reason
        try:
            want = iface_path.read_text()
        except (OSError, UnicodeDecodeError):
            return None, "no integrity record of its interface"
        names = [ln.split()[0] for ln in want.splitlines() if ln and not ln.startswith(("in ", "out "))]
        try:
            got = "".join(_interface(ca.external(n, str(so_path))) for n in names)
        except RuntimeError:
            return None, f"does not load as the Functions {names}"
        return (so_path, None) if got == want and names else (None, "interface differs from its record")

    return _cached(entry, so_path, load, produce, cache_dir, cc, flags, verbose, hit="cache hit (library)")
