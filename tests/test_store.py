"""casmm.store: the results store (RowStore) and the run cache (ArrayCache) under faults.

Kills are simulated here by writing what a killed writer leaves (a line without its newline, an
empty file); tests/reliability/test_store_kill.py kills real writers. A second writer is a real
second process, because ``flock`` locks are per open file, and one process may take a store over.
"""

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from casmm.errors import CasmmError, ConfigError
from casmm.store import STALE_TMP_S, ArrayCache, RowStore, atomic_write_text, digest

REPO = Path(__file__).resolve().parents[1]


def _lines(path):
    return Path(path).read_text().splitlines()


# ------------------------------------------------------------------------------------ RowStore basics

def test_rows_survive_reopening_in_order(tmp_path):
    p = tmp_path / "rows.jsonl"
    with RowStore(p, stamp="s1") as s:
        s.add({"key": "a", "v": 1.5})
        s.add({"key": "b", "v": [1, 2]})
        s.add({"key": "a", "v": 2.5})  # the same key again: the later row wins
        assert s.computed == 3 and len(s) == 2
    with RowStore(p, stamp="s1") as s:
        assert [r["key"] for r in s.values()] == ["a", "b"]
        assert s.get("a")["v"] == 2.5 and s.get("missing") is None
        assert s.reused == 1 and s.discarded == 0 and s.dropped_tail == 0
    assert _lines(p)[0] == json.dumps({"__stamp__": "s1"})


def test_non_finite_numbers_round_trip(tmp_path):
    p = tmp_path / "rows.jsonl"
    with RowStore(p) as s:
        s.add({"key": "k", "nan": float("nan"), "inf": float("inf"), "arr": np.float64(0.25)})
    with RowStore(p) as s:
        row = s.get("k")
    assert np.isnan(row["nan"]) and row["inf"] == float("inf") and row["arr"] == 0.25


def test_stale_stamp_and_fresh_discard(tmp_path):
    p = tmp_path / "rows.jsonl"
    with RowStore(p, stamp="old") as s:
        s.add({"key": "a"})
        s.add({"key": "b"})
    with RowStore(p, stamp="new") as s:
        assert len(s) == 0 and s.discarded == 2
        s.add({"key": "c"})
    with RowStore(p, stamp="new", fresh=True) as s:
        assert len(s) == 0 and s.discarded == 1
    assert _lines(p) == [json.dumps({"__stamp__": "new"})]


def test_bad_rows_are_refused_before_anything_is_written(tmp_path):
    p = tmp_path / "rows.jsonl"
    with RowStore(p) as s:
        before = p.read_bytes()
        with pytest.raises(ValueError, match="needs a 'key'"):
            s.add({"value": 1})
        with pytest.raises(TypeError):
            s.add({"key": "x", "value": object()})  # not JSON: nothing half-written
        assert p.read_bytes() == before and len(s) == 0 and s.computed == 0


# ------------------------------------------------------------------------------------ kills

def test_cut_last_line_is_dropped_and_the_next_row_starts_clean(tmp_path):
    """A kill inside a write leaves a line without its newline: opening drops it from the file, so the
    next row is not glued onto it (which would lose that row on the following open)."""
    p = tmp_path / "rows.jsonl"
    with RowStore(p, stamp="s") as s:
        s.add({"key": "a", "v": 1})
    whole = p.read_bytes()
    cut = json.dumps({"key": "b", "v": 2}).encode()[:9]
    p.write_bytes(whole + cut)
    with RowStore(p, stamp="s") as s:
        assert list(s.rows) == ["a"] and s.dropped_tail == len(cut)
        assert p.read_bytes() == whole
        s.add({"key": "b", "v": 2})
    with RowStore(p, stamp="s") as s:
        assert [r["key"] for r in s.values()] == ["a", "b"]


@pytest.mark.parametrize("content", [b"", b'{"__sta', b'{"__stamp__": "s"}'], ids=["empty", "cut-header", "no-newline"])
def test_file_left_by_a_kill_at_creation_opens_as_new(tmp_path, content):
    p = tmp_path / "rows.jsonl"
    p.write_bytes(content)
    with RowStore(p, stamp="s") as s:
        assert len(s) == 0
        s.add({"key": "a"})
    assert _lines(p) == [json.dumps({"__stamp__": "s"}), json.dumps({"key": "a"})]


# ------------------------------------------------------------------------------------ damaged files

@pytest.mark.parametrize("body, where", [
    (b'{"__stamp__": "s"}\n{"key": "a"}\nnot json\n{"key": "b"}\n', "line 3 is not a JSON row"),
    (b'{"__stamp__": "s"}\n[1, 2]\n', "line 2 is not a JSON row"),
    (b'{"__stamp__": "s"}\n{"no_key": 1}\n', "line 2 is not a JSON row"),
    (b'{"__stamp__": "s"}\n\xff\xfe\n', "is not UTF-8 text"),
    (b"case,rmse\n1,2\n", "line 1 is neither a store header nor a JSON row"),
], ids=["garbage-line", "list", "no-key", "binary", "foreign-csv"])
def test_damaged_file_names_the_file_and_the_way_out(tmp_path, body, where):
    p = tmp_path / "rows.jsonl"
    p.write_bytes(body)
    with pytest.raises(ConfigError) as info:
        RowStore(p, stamp="s")
    msg = str(info.value)
    assert str(p) in msg and where in msg and "--fresh" in msg and "delete the file" in msg
    assert "\n" not in msg
    assert p.read_bytes() == body  # never discarded without being asked
    with RowStore(p, stamp="s", fresh=True) as s:  # the advertised recovery works
        s.add({"key": "a"})
    with RowStore(p, stamp="s") as s:
        assert list(s.rows) == ["a"]


def test_foreign_file_is_not_discarded_by_a_stamp_change(tmp_path):
    p = tmp_path / "rows.jsonl"
    p.write_text("my notes\n")
    with pytest.raises(ConfigError, match="neither a store header"):
        RowStore(p, stamp="another")
    assert p.read_text() == "my notes\n"


def test_unopenable_path_is_one_line_error(tmp_path):
    folder = tmp_path / "rows.jsonl"
    folder.mkdir()
    with pytest.raises(ConfigError, match=rf"results store {folder}: cannot be opened for writing \(Is a directory\)"):
        RowStore(folder)
    with pytest.raises(CasmmError, match="cannot be opened"):
        RowStore("/proc/casmm-rows.jsonl")


def test_file_replaced_while_open_is_refused(tmp_path):
    p = tmp_path / "rows.jsonl"
    s = RowStore(p)
    s.add({"key": "a"})
    p.unlink()
    with pytest.raises(ConfigError, match="deleted or replaced while this run"):
        s.add({"key": "b"})
    s.close()


# ------------------------------------------------------------------------------------ one writer

_HOLDER = textwrap.dedent("""
    import sys
    from casmm.errors import ConfigError
    from casmm.store import RowStore
    try:
        s = RowStore(sys.argv[1], stamp="s", wait=sys.argv[2] == "wait")
    except ConfigError as exc:
        print("refused:", exc, flush=True)
        sys.exit(3)
    s.add({"key": sys.argv[3]})
    print("holding", flush=True)
    sys.stdin.readline()  # hold the store until the parent says so
""")


def _holder(path, key, wait=False):
    return subprocess.Popen([sys.executable, "-c", _HOLDER, str(path), "wait" if wait else "now", key], cwd=REPO,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_second_writer_in_another_process_is_refused(tmp_path):
    p = tmp_path / "rows.jsonl"
    s = RowStore(p, stamp="s")
    s.add({"key": "parent"})
    child = _holder(p, "child")
    out, err = child.communicate("\n", timeout=60)
    assert child.returncode == 3, err
    assert f"refused: results store {p}: another run holds it" in out
    s.close()  # released: now the other process gets it
    child = _holder(p, "child")
    assert child.stdout.readline().strip() == "holding"
    with pytest.raises(ConfigError, match="another run holds it"):
        RowStore(p, stamp="s")  # and this process is refused while the child holds it
    child.communicate("\n", timeout=60)
    assert child.returncode == 0
    with RowStore(p, stamp="s") as s:
        assert sorted(s.rows) == ["child", "parent"]


def test_wait_blocks_until_the_holder_finishes(tmp_path):
    p = tmp_path / "rows.jsonl"
    with RowStore(p, stamp="s") as s:
        s.add({"key": "first"})
        child = _holder(p, "second", wait=True)
        time.sleep(0.5)  # the child is blocked on the lock meanwhile (no timing is asserted)
        assert child.poll() is None
    assert child.stdout.readline().strip() == "holding"  # got it once the parent closed
    child.communicate("\n", timeout=60)
    assert child.returncode == 0
    with RowStore(p, stamp="s") as s:
        assert list(s.rows) == ["first", "second"]


def test_same_process_reopen_takes_the_store_over(tmp_path):
    p = tmp_path / "rows.jsonl"
    s = RowStore(p)
    s.add({"key": "a"})
    s2 = RowStore(p)  # e.g. `s = RowStore(p)` again: the old object still exists while the new one opens
    with pytest.raises(ConfigError, match="closed"):
        s.add({"key": "b"})
    s2.add({"key": "c"})
    s.close()  # closing the old object again does not release the new one's lock
    child = _holder(p, "x")
    out, _ = child.communicate("\n", timeout=60)
    assert "another run holds it" in out
    s2.close()
    assert [json.loads(ln)["key"] for ln in _lines(p)[1:]] == ["a", "c"]


def test_lock_is_released_when_the_store_is_dropped(tmp_path):
    p = tmp_path / "rows.jsonl"
    s = RowStore(p)
    s.add({"key": "a"})
    del s  # CPython closes the descriptor at once
    child = _holder(p, "b")
    assert child.stdout.readline().strip() == "holding"
    child.communicate("\n", timeout=60)


# ------------------------------------------------------------------------------------ ArrayCache

def _put(tmp_path):
    cache = ArrayCache(tmp_path / "cache")
    arrays = {"x": np.linspace(0, 1, 2000).reshape(200, 10), "t": np.arange(200.0)}
    path = cache.put("k1", arrays, {"dt": 1e-3, "provenance": {"a": 1}})
    return cache, arrays, path


def test_array_cache_round_trip(tmp_path):
    cache, arrays, path = _put(tmp_path)
    got, meta = cache.get("k1")
    assert meta == {"dt": 1e-3, "provenance": {"a": 1}}
    assert set(got) == set(arrays) and all(np.array_equal(got[k], arrays[k]) for k in arrays)
    assert cache.get("other") is None
    assert [p.name for p in cache.folder.iterdir()] == ["k1.npz"]  # no temporary left


def _zero(data, start, n):
    out = bytearray(data)
    out[start:start + n] = bytes(n)
    return bytes(out)


@pytest.mark.parametrize("damage", [
    lambda b: b[: len(b) // 2],  # truncated: BadZipFile (not an OSError/ValueError: escaped before)
    lambda b: _zero(b, len(b) // 3, 4096),  # zeroed block in an array: bad CRC
    lambda b: _zero(b, 0, 64),  # zeroed header: not an npz
    lambda b: _zero(b, len(b) - 40, 40),  # zeroed end of the zip directory
    lambda b: b"",
    lambda b: bytes(np.random.default_rng(5).integers(0, 256, 3000, dtype=np.uint8)),
], ids=["truncated", "zeroed-block", "zeroed-header", "zeroed-tail", "empty", "junk"])
def test_damaged_npz_is_a_miss_and_the_next_put_repairs_it(tmp_path, damage):
    cache, arrays, path = _put(tmp_path)
    path.write_bytes(damage(path.read_bytes()))
    assert cache.get("k1") is None
    cache.put("k1", arrays, {"dt": 1e-3})
    got, meta = cache.get("k1")
    assert np.array_equal(got["x"], arrays["x"]) and meta == {"dt": 1e-3}


def test_npz_with_a_meta_that_is_not_a_record_is_a_miss(tmp_path):
    cache = ArrayCache(tmp_path)
    np.savez(cache.path("k"), __meta__=json.dumps([1, 2]), x=np.zeros(2))
    assert cache.get("k") is None
    np.savez(cache.path("k"), __meta__="{not json", x=np.zeros(2))
    assert cache.get("k") is None


def _aged(path, seconds):
    t = time.time() - seconds
    os.utime(path, (t, t))
    return path


def test_temporaries_of_killed_writers_are_removed(tmp_path):
    cache, arrays, _ = _put(tmp_path)
    old_npz = cache.folder / ".k2.abc123.npz"  # a put killed before its rename
    old_npz.write_bytes(b"half")
    _aged(old_npz, STALE_TMP_S + 60)
    young_npz = cache.folder / ".k3.def456.npz"  # a put in progress in another process
    young_npz.write_bytes(b"half")
    cache.put("k4", arrays)
    assert not old_npz.exists() and young_npz.exists()

    report = tmp_path / "table6.md"
    old_tmp = tmp_path / ".table6.md.xyz.tmp"
    old_tmp.write_text("half")
    _aged(old_tmp, STALE_TMP_S + 60)
    other = tmp_path / ".other.md.xyz.tmp"  # another file's temporary: not this write's business
    other.write_text("half")
    _aged(other, STALE_TMP_S + 60)
    atomic_write_text(report, "| a |\n")
    assert report.read_text() == "| a |\n" and not old_tmp.exists() and other.exists()


def test_digest_is_stable_and_separates_types():
    a = digest("x", np.arange(3.0), {"b": 1, "a": 2})
    assert a == digest("x", np.arange(3), {"a": 2, "b": 1})  # float64 bytes, sorted keys
    assert len(a) == 64 and digest("x", length=12) == digest("x")[:12]
    assert digest(b"abc") == digest("abc")


def test_atomic_writes_give_ordinary_file_modes(tmp_path):
    """mkstemp creates 0600 files; a results file must get the mode open() would give (umask)."""
    import os
    import stat

    from casmm.store import ArrayCache, atomic_write_text

    mask = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "a.md", "x\n")
        q = ArrayCache(tmp_path / "c").put("k", {"a": np.zeros(2)})
    finally:
        os.umask(mask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644
    assert stat.S_IMODE(q.stat().st_mode) == 0o644


def test_progress_log_prefix_and_quiet(capsys):
    import logging

    from casmm.store import configure_progress_log

    log = configure_progress_log(logging.getLogger("casmm.test.progress"), "study", quiet=False)
    log.info("row 1/2")
    configure_progress_log(log, "study", quiet=True).info("hidden")
    log.warning("kept")
    err = capsys.readouterr().err
    assert err == "study: row 1/2\nstudy: kept\n"
