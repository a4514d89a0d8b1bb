"""The compiled-C backend: same numbers as the VM, on-disk cache, concurrency, errors.

Compiled and VM results must agree to 1e-12 relative: both evaluate the same
operations in IEEE double, so only libm and instruction-selection round-off
(~1e-16 per operation) can differ. Every test uses its own ``tmp_path``
cache so nothing touches ~/.cache.
"""

import os
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import casmm
import casmm.compiled as cm
from casmm.compiled import CompileError, compile_function, compiler_available, default_cache_dir

REL_TOL = 1e-12
REPO = Path(__file__).resolve().parents[1]

requires_cc = pytest.mark.skipif(
    not compiler_available(),
    reason="no C compiler found ($CC, cc, gcc, clang); the compiled backend is optional")


def codegen(test):
    return pytest.mark.codegen(requires_cc(test))


def _rel(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def _random_inputs(f, rng):
    return [ca.DM(f.sparsity_in(i), rng.uniform(-1, 1, f.nnz_in(i))) for i in range(f.n_in())]


def _outputs(f, args):
    return [r.full() for r in f.call(args)]


def _entries(cache):
    return sorted(p for p in cache.iterdir() if p.is_dir() and not p.name.startswith("."))


# --- test Functions ---------------------------------------------------------------------------

def _sx_function(a=0.5):
    x = ca.SX.sym("x", 3)
    A = ca.SX.sym("A", 2, 3)
    S = ca.SX.sym("S", ca.Sparsity.lower(3))  # sparse input: sparsity must survive
    y = ca.mtimes(A, x) + ca.sin(x[:2]) * a
    z = ca.sumsqr(x) * ca.exp(-A[0, 0]) + ca.trace(S) * ca.atan2(x[0], 1 + x[1] ** 2)
    return ca.Function("sxf", [x, A, S], [y, z, ca.mtimes(S, x)], ["x", "A", "S"], ["y", "z", "Sx"])


def _mx_function():
    inner = _sx_function()
    q = ca.MX.sym("q", 3)
    M = ca.MX.sym("M", 3, 3)
    y, z, sx = inner(q, M[:2, :], ca.tril(M))
    w = ca.if_else(z > 0.3, ca.norm_2(q) * y, ca.fmax(y, -0.2))
    return ca.Function("mxf", [q, M], [w, ca.mtimes([q.T, M, q]) + z, ca.reshape(sx, 1, 3)],
                       ["q", "M"], ["w", "qMq", "Sx"])


def _rk4_step(name="rk4", damping=0.3):
    """RK4 step of 5 coupled damped pendulums (10 states), non-chaotic at these gains."""
    x, u, p = ca.SX.sym("x", 10), ca.SX.sym("u", 2), ca.SX.sym("p", 2)

    def ode(x):
        th, om = x[:5], x[5:]
        acc = [-p[0] * ca.sin(th[i]) - damping * om[i]
               + (p[1] * ca.sin(th[i - 1] - th[i]) if i > 0 else 0)
               + (p[1] * ca.sin(th[i + 1] - th[i]) if i < 4 else 0) for i in range(5)]
        acc[0] += u[0]
        acc[4] += u[1] * ca.cos(th[4])
        return ca.vertcat(om, *acc)

    h = 0.01
    k1 = ode(x)
    k2 = ode(x + h / 2 * k1)
    k3 = ode(x + h / 2 * k2)
    k4 = ode(x + h * k3)
    return ca.Function(name, [x, u, p], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)], ["x", "u", "p"], ["xn"])


def _mapaccum(n=40):
    return _rk4_step().mapaccum("sim", n, [0], [0])


# --- VM agreement -----------------------------------------------------------------------------

@codegen
@pytest.mark.parametrize("build", [_sx_function, _mx_function, _mapaccum], ids=["SX", "MX", "mapaccum"])
def test_compiled_matches_vm(build, rng, tmp_path):
    f = build()
    g = compile_function(f, cache_dir=tmp_path)
    assert g.is_a("External") and g.name() == f.name()
    assert (g.name_in(), g.name_out()) == (f.name_in(), f.name_out())
    assert [g.sparsity_in(i) for i in range(g.n_in())] == [f.sparsity_in(i) for i in range(f.n_in())]
    assert [g.sparsity_out(i) for i in range(g.n_out())] == [f.sparsity_out(i) for i in range(f.n_out())]
    for _ in range(5):
        args = _random_inputs(f, rng)
        for got, want in zip(_outputs(g, args), _outputs(f, args)):
            assert _rel(got, want) <= REL_TOL
    # keyword calls work by the kept names
    args = dict(zip(f.name_in(), _random_inputs(f, rng)))
    got, want = g(**args), f(**args)
    assert all(_rel(got[k].full(), want[k].full()) <= REL_TOL for k in want)


# --- cache ------------------------------------------------------------------------------------

@codegen
def test_second_call_hits_cache(tmp_path, monkeypatch, rng):
    f = _sx_function()
    compile_function(f, cache_dir=tmp_path)
    (entry,) = _entries(tmp_path)
    so = entry / "libsxf.so"
    assert (entry / "sxf.c").is_file()
    before = so.stat()

    def no_compile(cmd):
        raise AssertionError(f"cache hit expected, but the compiler was run: {cmd}")

    monkeypatch.setattr(cm, "_run_compiler", no_compile)
    g = compile_function(_sx_function(), cache_dir=tmp_path)  # a new Python object, same expression
    after = so.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    args = _random_inputs(f, rng)
    assert _rel(_outputs(g, args)[1], _outputs(f, args)[1]) <= REL_TOL


@codegen
def test_cache_key_follows_expression_and_flags(tmp_path):
    compile_function(_sx_function(0.5), cache_dir=tmp_path)
    compile_function(_sx_function(0.5), cache_dir=tmp_path)
    assert len(_entries(tmp_path)) == 1
    compile_function(_sx_function(0.25), cache_dir=tmp_path)  # different constant
    assert len(_entries(tmp_path)) == 2
    compile_function(_sx_function(0.5), cache_dir=tmp_path, flags=("-O0",))
    assert len(_entries(tmp_path)) == 3


_CHILD = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    import numpy as np
    import casmm.compiled as cm
    from tests.test_compiled import _rk4_step

    cache, ready, go = sys.argv[1:4]
    calls = []
    run = cm._run_compiler
    cm._run_compiler = lambda cmd: (calls.append(cmd), run(cmd))
    f = _rk4_step("race", damping=0.123).mapaccum("race_sim", 30, [0], [0])
    Path(ready).touch()
    while not os.path.exists(go):
        time.sleep(0.001)
    g = cm.compile_function(f, cache_dir=cache, verbose=True)
    x, u, p = np.linspace(-1, 1, 10), np.ones((2, 30)), np.array([9.8, 2.0])
    assert np.abs(g(x, u, p).full() - f(x, u, p).full()).max() <= 1e-12
    print(len(calls))
""")


@codegen
def test_concurrent_processes_compile_once(tmp_path):
    cache = tmp_path / "cache"
    go = tmp_path / "go"
    readies = [tmp_path / f"ready{i}" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", _CHILD, str(cache), str(r), str(go)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for r in readies]
    try:
        # release both at once, after their imports, so the compiles overlap
        for _ in range(6000):
            if all(r.exists() for r in readies) or any(p.poll() is not None for p in procs):
                break
            time.sleep(0.01)
        go.touch()
        results = [p.communicate(timeout=120) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (out, err) in zip(procs, results):
        assert p.returncode == 0, err
    compiles = [int(out.split()[-1]) for out, _ in results]
    assert sorted(compiles) == [0, 1]  # exactly one compile; the other process reused it
    reuser_log = results[compiles.index(0)][1]
    assert "compiled by another process" in reuser_log or "cache hit" in reuser_log
    (entry,) = _entries(cache)
    assert sorted(p.name for p in entry.iterdir()) == [".lock", "librace_sim.so", "librace_sim.so.sha256",
                                                       "race_sim.c"]
    assert not [p for p in cache.iterdir() if p.name.startswith(".tmp")]


def _replace_bytes(path, data):
    # Tampering as a new file: writing a loaded library in place would crash
    # this process (its pages are mapped), which no cache can prevent.
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


@codegen
def test_partial_or_corrupt_entry_is_rebuilt(tmp_path, rng):
    f = _sx_function()
    args = _random_inputs(f, rng)
    want = _outputs(f, args)

    def check():
        # drop the Function at once so the library is unloaded before the next tampering
        assert _rel(_outputs(compile_function(f, cache_dir=tmp_path), args)[2], want[2]) <= REL_TOL

    check()
    (entry,) = _entries(tmp_path)
    so = entry / "libsxf.so"
    good = so.read_bytes()

    so.unlink()  # source published, library missing: an interrupted publish
    check()
    assert so.read_bytes() == good

    _replace_bytes(so, b"\x7fELF truncated")  # present but not loadable
    with pytest.warns(cm.DamagedCacheWarning, match=r"libsxf\.so \(size 14 B, recorded"):
        check()
    assert so.read_bytes() == good

    # a loadable library with another interface under the same name
    other_cache = tmp_path / "other"
    x = ca.SX.sym("x", 2)
    compile_function(ca.Function("sxf", [x], [2 * x]), cache_dir=other_cache)
    (other_entry,) = _entries(other_cache)
    _replace_bytes(so, (other_entry / "libsxf.so").read_bytes())
    with pytest.warns(cm.DamagedCacheWarning, match="damaged cache entry"):
        check()
    assert so.read_bytes() == good


# --- integrity: damaged libraries are never loaded --------------------------------------------

_DAMAGE_CHILD = textwrap.dedent("""
    import sys, warnings
    import numpy as np
    import casmm.compiled as cm
    from tests.test_compiled import _sx_function, _random_inputs, _outputs, _rel

    warnings.simplefilter("always")
    f = _sx_function()
    g = cm.compile_function(f, cache_dir=sys.argv[1])
    args = _random_inputs(f, np.random.default_rng(3))
    print(max(_rel(a, b) for a, b in zip(_outputs(g, args), _outputs(f, args))))
""")


def _run_child(script, cache):
    """Run ``script`` (load or rebuild the test library) in a fresh process: a crash is a failed test,
    not a dead pytest. Returns the child's largest relative error against the VM, and its stderr."""
    proc = subprocess.run([sys.executable, "-c", script, str(cache)], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, f"child died with status {proc.returncode} (SIGBUS = -7, SIGSEGV = -11):\n{proc.stderr}"
    return float(proc.stdout.split()[-1]), proc.stderr


def _damage_child(cache):
    return _run_child(_DAMAGE_CHILD, cache)


def _truncate(so):
    os.truncate(so, so.stat().st_size // 2)


def _zero_block(so):
    # 8 KiB of zeros from byte 4096: the ELF program headers stay valid, so dlopen maps the file
    # and the old cache crashed (SIGSEGV) when the zeroed code or relocations were touched
    with open(so, "r+b") as fh:
        fh.seek(4096)
        fh.write(bytes(8192))


def _empty(so):
    so.write_bytes(b"")


@codegen
@pytest.mark.parametrize("damage", [_truncate, _zero_block, _empty], ids=["truncated", "zeroed-block", "empty"])
def test_damaged_library_is_rebuilt_not_loaded(tmp_path, damage):
    """Damaged in place (the parent never loads it): the next process warns, rebuilds, computes right.

    Before the integrity record, the truncated library died with SIGBUS and the zeroed block with
    SIGSEGV, on every run until the entry was deleted by hand.
    """
    err0, log = _damage_child(tmp_path)
    assert err0 <= REL_TOL and "damaged" not in log
    (entry,) = _entries(tmp_path)
    so = entry / "libsxf.so"
    good = so.read_bytes()
    sha, size = (entry / "libsxf.so.sha256").read_text().split()
    assert int(size) == len(good) and sha == cm.hashlib.sha256(good).hexdigest()

    damage(so)
    assert so.read_bytes() != good
    err, log = _damage_child(tmp_path)
    assert err <= REL_TOL
    warning_lines = [ln for ln in log.splitlines() if "DamagedCacheWarning" in ln]
    assert len(warning_lines) == 1 and str(so) in warning_lines[0] and "rebuilding it" in warning_lines[0], log
    assert so.read_bytes() == good  # the same source, compiler and flags give the same library

    _, log = _damage_child(tmp_path)  # and the rebuilt entry is a plain cache hit again
    assert "DamagedCacheWarning" not in log


@codegen
def test_damaged_or_missing_record_rebuilds(tmp_path, rng, monkeypatch):
    f = _sx_function()
    compile_function(f, cache_dir=tmp_path)
    (entry,) = _entries(tmp_path)
    record = entry / "libsxf.so.sha256"
    calls = []
    run = cm._run_compiler
    monkeypatch.setattr(cm, "_run_compiler", lambda cmd: (calls.append(cmd), run(cmd)))

    record.unlink()  # an entry of an older casmm: rebuilt quietly
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        compile_function(f, cache_dir=tmp_path)
    assert len(calls) == 1 and record.is_file()

    record.write_text("not a record\n")
    with pytest.warns(cm.DamagedCacheWarning, match="integrity record malformed"):
        g = compile_function(f, cache_dir=tmp_path)
    assert len(calls) == 2
    args = _random_inputs(f, rng)
    assert _rel(_outputs(g, args)[0], _outputs(f, args)[0]) <= REL_TOL


def _dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid  # exited and reaped; reuse within the test is as unlikely as it is harmless


@codegen
def test_orphan_build_folders_are_removed(tmp_path):
    """A compile killed midway leaves .tmp-*; the next use removes those whose owner is gone or that are old."""
    host = cm.socket.gethostname()

    def folder(name, owner=None, age_s=0.0):
        p = tmp_path / name
        p.mkdir()
        (p / "sxf.c").write_text("/* half a build */")
        if owner is not None:
            (p / "owner").write_text(owner)
        t = time.time() - age_s
        os.utime(p, (t, t))
        return p

    dead = folder(".tmp-aaaaaaaaaaaa-dead", owner=f"{host} {_dead_pid()}")
    old = folder(".tmp-bbbbbbbbbbbb-old", age_s=cm.STALE_TMP_S + 60)  # no owner record: the age rule
    live = folder(".tmp-cccccccccccc-live", owner=f"{host} {os.getpid()}")  # a compile in progress
    foreign = folder(".tmp-dddddddddddd-foreign", owner=f"another-host-{host} 1")  # pid means nothing here
    young = folder(".tmp-eeeeeeeeeeee-young")
    not_tmp = folder("notes-.tmp", age_s=cm.STALE_TMP_S + 60)
    compile_function(_sx_function(), cache_dir=tmp_path)
    assert not dead.exists() and not old.exists()
    assert live.exists() and foreign.exists() and young.exists() and not_tmp.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp") and p not in (live, foreign, young)]


@codegen
def test_build_folder_records_its_owner(tmp_path, monkeypatch):
    seen = []
    run = cm._run_compiler

    def spy(cmd):
        build = Path(cmd[cmd.index("-o") + 1]).parent
        seen.append((build / "owner").read_text().split())
        run(cmd)

    monkeypatch.setattr(cm, "_run_compiler", spy)
    compile_function(_sx_function(), cache_dir=tmp_path)
    assert seen == [[cm.socket.gethostname(), str(os.getpid())]]


# --- derivatives ------------------------------------------------------------------------------

def _ad_outputs(f, rng):
    """Jacobian of all outputs w.r.t. all inputs and a gradient, through an MX call of f."""
    syms = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = f.call(syms)
    y = ca.vertcat(*[ca.vec(o) for o in outs])
    x = ca.vertcat(*[ca.vec(s) for s in syms])
    J = ca.jacobian(y, x)
    grad = ca.gradient(ca.sumsqr(y) + ca.sum1(ca.sin(y)), x)
    H = ca.Function("H", syms, [J, grad])
    args = [ca.DM(f.sparsity_in(i), v) for i, v in
            enumerate(rng.uniform(-1, 1, f.nnz_in(i)) for i in range(f.n_in()))]
    return J.sparsity(), [r.full() for r in H.call(args)]


@codegen
@pytest.mark.parametrize("build", [_sx_function, _mx_function, _mapaccum], ids=["SX", "MX", "mapaccum"])
def test_ad_through_compiled_matches_vm(build, tmp_path):
    f = build()
    g = compile_function(f, cache_dir=tmp_path, with_derivatives=True)
    sp_g, (J_g, grad_g) = _ad_outputs(g, np.random.default_rng(7))
    sp_f, (J_f, grad_f) = _ad_outputs(f, np.random.default_rng(7))
    assert _rel(J_g, J_f) <= REL_TOL
    assert _rel(grad_g, grad_f) <= REL_TOL
    # every test Function is small enough for its compiled Jacobian pattern
    assert sp_g == sp_f


@codegen
def test_ad_through_mapaccum_of_compiled_step(tmp_path):
    # the pattern for long horizons: compile the step, map it in CasADi
    step = _rk4_step()
    sim_vm = step.mapaccum("sim", 60, [0], [0])
    sim_cc = compile_function(step, cache_dir=tmp_path, with_derivatives=True).mapaccum("sim", 60, [0], [0])
    sp_cc, (J_cc, grad_cc) = _ad_outputs(sim_cc, np.random.default_rng(1))
    sp_vm, (J_vm, grad_vm) = _ad_outputs(sim_vm, np.random.default_rng(1))
    assert sp_cc == sp_vm
    assert _rel(J_cc, J_vm) <= REL_TOL and _rel(grad_cc, grad_vm) <= REL_TOL


@codegen
def test_no_derivatives_unless_asked(tmp_path):
    g = compile_function(_sx_function(), cache_dir=tmp_path)
    x = ca.MX.sym("x", 3)
    with pytest.raises(RuntimeError, match="[Dd]erivative"):
        ca.jacobian(g(x, ca.DM.ones(2, 3), ca.DM.eye(3))[0], x)


def test_derivatives_of_long_mapaccum_refused_with_advice():
    f = _rk4_step().mapaccum("sim", 12000, [0], [0])
    with pytest.raises(ValueError, match=r"with_derivatives.*'sim'.*mapaccum"):
        compile_function(f, with_derivatives=True, compiler="no-such-cc")


# --- errors -----------------------------------------------------------------------------------

def test_no_compiler_names_what_was_tried(tmp_path):
    assert not compiler_available("no-such-cc")
    with pytest.raises(CompileError, match=r"no C compiler found \(tried 'no-such-cc'.*VM backend"):
        compile_function(_sx_function(), cache_dir=tmp_path, compiler="no-such-cc")
    assert not list(tmp_path.iterdir())


def test_cc_environment_variable_is_used(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-cc-from-env")
    assert not compiler_available()
    with pytest.raises(CompileError, match=r"'no-such-cc-from-env' from \$CC"):
        compile_function(_sx_function(), cache_dir=tmp_path)


@codegen
def test_unwritable_cache_dir_is_named():
    with pytest.raises(CompileError, match=r"cache_dir /proc/casmm-cache: folder is not writable"):
        compile_function(_sx_function(), cache_dir="/proc/casmm-cache")


@codegen
def test_compiler_failure_reports_stderr_and_command(tmp_path):
    with pytest.raises(CompileError) as info:
        compile_function(_sx_function(), cache_dir=tmp_path, flags=("-fcasmm-no-such-flag",))
    err = info.value
    assert "C compiler failed" in str(err) and "-fcasmm-no-such-flag" in str(err)
    assert "-fcasmm-no-such-flag" in err.command and "casmm-no-such-flag" in err.stderr
    assert not list(tmp_path.glob("*/*.so")) and not list(tmp_path.glob(".tmp*"))


def test_argument_types_are_checked(tmp_path):
    with pytest.raises(TypeError, match=r"flags: expected a tuple of strings such as \('-O2',\), got the string"):
        compile_function(_sx_function(), flags="-O2", cache_dir=tmp_path)
    with pytest.raises(TypeError, match="flags: every flag must be a non-empty string"):
        compile_function(_sx_function(), flags=("-O2", 3), cache_dir=tmp_path)
    with pytest.raises(TypeError, match="f: expected a casadi.Function, got SX"):
        compile_function(ca.SX.sym("x"), cache_dir=tmp_path)
    with pytest.raises(TypeError, match="compiler: expected a command"):
        compile_function(_sx_function(), compiler="", cache_dir=tmp_path)


def test_default_cache_dir(monkeypatch, tmp_path):
    # the one cache root of casmm.store.cache_dir: $CASMM_CACHE_DIR, else the per-user folder
    from platformdirs import user_cache_dir

    monkeypatch.setenv("CASMM_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c" / "compiled"
    monkeypatch.delenv("CASMM_CACHE_DIR")
    assert default_cache_dir() == Path(user_cache_dir("casmm", appauthor=False)) / "compiled"
    assert Path(casmm.__file__).resolve().parent not in default_cache_dir().resolve().parents


# --- compile_keyed: a cheap caller key, no build on a hit ---------------------------------------

@codegen
def test_keyed_hit_skips_the_build_and_keeps_the_checks(tmp_path, rng):
    builds = []

    def build():
        builds.append(1)
        return _sx_function()

    g = cm.compile_keyed("sxf v1", build, name="sxf", cache_dir=tmp_path)
    f = _sx_function()
    args = _random_inputs(f, rng)
    assert builds == [1] and _rel(_outputs(g, args)[0], _outputs(f, args)[0]) <= REL_TOL
    (entry,) = _entries(tmp_path)
    assert (entry / "libsxf.so").is_file() and (entry / "libsxf.so.sha256").is_file()
    assert (entry / "libsxf.so.iface").is_file()
    g2 = cm.compile_keyed("sxf v1", build, name="sxf", cache_dir=tmp_path)   # a hit: build not called
    assert builds == [1] and _rel(_outputs(g2, args)[1], _outputs(f, args)[1]) <= REL_TOL
    cm.compile_keyed("sxf v2", build, name="sxf", cache_dir=tmp_path)        # another key: built again
    assert builds == [1, 1] and len(_entries(tmp_path)) == 2



_KEYED_CHILD = textwrap.dedent("""
    import sys, warnings
    import numpy as np
    import casmm.compiled as cm
    from tests.test_compiled import _sx_function, _random_inputs, _outputs, _rel

    warnings.simplefilter("always")
    f = _sx_function()
    g = cm.compile_keyed("sxf v1", _sx_function, name="sxf", cache_dir=sys.argv[1])
    args = _random_inputs(f, np.random.default_rng(3))
    print(max(_rel(a, b) for a, b in zip(_outputs(g, args), _outputs(f, args))))
""")


def _keyed_child(cache):
    return _run_child(_KEYED_CHILD, cache)


@codegen
def test_keyed_entry_damaged_or_with_another_interface_is_rebuilt(tmp_path):
    """The integrity record guards every keyed load too (damage in a child: a loaded library must not change)."""
    err, log = _keyed_child(tmp_path)
    assert err <= REL_TOL and "Damaged" not in log
    (entry,) = _entries(tmp_path)
    so, iface = entry / "libsxf.so", entry / "libsxf.so.iface"
    _truncate(so)
    err, log = _keyed_child(tmp_path)
    assert err <= REL_TOL and "DamagedCacheWarning" in log and "rebuilding it" in log, log
    iface.write_text(iface.read_text().replace("in x 3x1", "in x 4x1"))
    err, log = _keyed_child(tmp_path)
    assert err <= REL_TOL and "interface differs" in log, log
    err, log = _keyed_child(tmp_path)
    assert "Damaged" not in log


@codegen
def test_keyed_build_must_return_the_named_function(tmp_path):
    with pytest.raises(TypeError, match="named 'other'"):
        cm.compile_keyed("k", _sx_function, name="other", cache_dir=tmp_path)
    with pytest.raises(TypeError, match="key"):
        cm.compile_keyed("", _sx_function, name="sxf", cache_dir=tmp_path)


def test_native_flags_key_on_the_cpu(monkeypatch):
    cc = ["/usr/bin/cc"]
    a = cm._cache_key("src", cc, ("-O3", "-march=native"))
    assert cm._cache_key("src", cc, ("-O1",)) == cm._cache_key("src", cc, ("-O1",))
    monkeypatch.setattr(cm, "_cpu_identity", lambda: "another cpu")
    assert cm._cache_key("src", cc, ("-O3", "-march=native")) != a          # another host: another entry
    assert cm._cache_key("src", cc, ("-O1",)) == cm._cache_key("src", cc, ("-O1",))


def test_longest_function_lines_picks_the_long_generated_function():
    """compile_function's large_flags trigger: the longest top-level function of a generated source."""
    from casmm.compiled import LARGE_FUNCTION_LINES, longest_function_lines

    body = "\n".join(f"  a{i}=a{i - 1}+1.;" for i in range(1, 40))
    src = ("static int casadi_f0(const casadi_real** arg) {\n  a0=1.;\n}\n"
           f"static int casadi_f1(const casadi_real** arg) {{\n{body}\n}}\n")
    assert longest_function_lines(src) == 40
    assert LARGE_FUNCTION_LINES > 1600  # the closed-loop stage (~1,600 lines) keeps -O3
