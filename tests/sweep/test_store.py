"""The sweep store: resume after an interrupted run (0 lost, 0 duplicated), merging, refusals."""

import shutil

import numpy as np
import pytest

from casmm.errors import ConfigError
from casmm.sweep import SweepStore, read_table, run_sweep, spec_from_dict
from casmm.sweep.run import payload_of
from tests.sweep.conftest import assert_same_rows, small_raw, store_rows


class Interrupt(Exception):
    pass


def test_interrupted_sweep_resumes_to_the_same_store(tmp_path, monkeypatch, small_spec):
    """A run stopped in the middle (an exception after its 2nd part, as a kill would stop it) and rerun
    gives the rows of an uninterrupted run: every index once, every value bit for bit."""
    full = run_sweep(small_spec, tmp_path / "full", workers=1)
    assert full.computed == 24 and full.chunks == 5
    write = SweepStore.write_part
    calls = {"n": 0}

    def dying_write(self, cols):
        if calls["n"] == 2:
            raise Interrupt
        calls["n"] += 1
        return write(self, cols)

    monkeypatch.setattr(SweepStore, "write_part", dying_write)
    with pytest.raises(Interrupt):
        run_sweep(small_spec, tmp_path / "cut", workers=1)
    monkeypatch.setattr(SweepStore, "write_part", write)
    table, _ = read_table(tmp_path / "cut")
    assert sorted(table.column("index").to_pylist()) == list(range(10))      # two whole chunks, nothing else
    again = run_sweep(small_spec, tmp_path / "cut", workers=2)
    assert (again.computed, again.reused) == (14, 10)
    assert again.info["duplicates"] == 0 and again.info["conflicts"] == 0
    assert_same_rows(store_rows(tmp_path / "full"), store_rows(tmp_path / "cut"))
    assert list(store_rows(tmp_path / "cut")["index"]) == list(range(24))
    # nothing left to do
    assert run_sweep(small_spec, tmp_path / "cut").computed == 0


def test_rechunked_and_extended_reruns_merge_without_duplicates(tmp_path, small_spec):
    run_sweep(small_spec.with_n(10), tmp_path / "a", workers=1)
    # a copy of a part under another name: the same rows twice (as if a chunk were written twice)
    parts = sorted((tmp_path / "a" / "parts").glob("part-*.parquet"))
    shutil.copy(parts[0], parts[0].with_name(parts[0].name.replace(".parquet", "x.parquet")))
    more = run_sweep(spec_from_dict(small_raw(chunk=7)), tmp_path / "a", workers=1)   # n = 24 now
    assert (more.computed, more.reused) == (14, 10)
    table, info = read_table(tmp_path / "a")
    assert info["duplicates"] == 5 and info["conflicts"] == 0
    assert table.column("index").to_pylist() == list(range(24))
    run_sweep(small_spec, tmp_path / "b", workers=1)
    assert_same_rows(store_rows(tmp_path / "a"), store_rows(tmp_path / "b"))
    # each row is keyed by code, spec and index
    keys = table.column("key").to_pylist()
    assert len(set(keys)) == 24


def test_store_refuses_another_spec_and_a_second_writer(tmp_path, small_spec):
    run_sweep(small_spec.with_n(5), tmp_path, workers=1)
    other = spec_from_dict(small_raw(seed=99))
    with pytest.raises(ConfigError, match="of another spec"):
        run_sweep(other, tmp_path)
    with SweepStore(tmp_path, small_spec, payload_of(small_spec)), \
            pytest.raises(ConfigError, match="another sweep is writing it"):
        SweepStore(tmp_path, small_spec, payload_of(small_spec))
    fresh = run_sweep(other.with_n(5), tmp_path, fresh=True)
    assert fresh.computed == 5


def test_stale_parts_of_other_code_are_ignored(tmp_path, small_spec):
    run_sweep(small_spec.with_n(5), tmp_path, workers=1)
    part = next((tmp_path / "parts").glob("part-*.parquet"))
    shutil.copy(part, tmp_path / "parts" / ("part-0000000000000000-" + part.name.split("-", 2)[2]))
    table, info = read_table(tmp_path, SweepStore(tmp_path, small_spec, payload_of(small_spec)).key)
    assert info["stale_parts"] == 1 and table.num_rows == 5
    # a damaged part is named
    part.write_bytes(b"not parquet")
    with pytest.raises(ConfigError, match="damaged part"):
        read_table(tmp_path)


def test_columns_hold_inputs_metrics_and_divergence(tmp_path, small_spec):
    run_sweep(small_spec.with_n(5), tmp_path, workers=1)
    cols = store_rows(tmp_path)
    for name, _ in small_spec.variables:
        assert f"in.{name}" in cols
    for i in range(5):
        s = small_spec.sample(i)
        assert all(cols[f"in.{k}"][i] == v for k, v in s.values.items())
    assert np.isnan(cols["diverged_at"]).all() and np.isfinite(cols["rmse_x"]).all()
    assert set(cols["structure"]) == {"continuous"}
