"""Small sweeps for the tests: a 0.3 s horizon (300 steps) keeps every run a few milliseconds."""

import numpy as np
import pytest

from casmm.sweep import read_table, spec_from_dict

#: A short horizon: T1, T2, T3 = 0.1, 0.2, 0.3 s (contact from 0.1 to 0.2 s).
SHORT = [0.1, 0.2, 0.3]


def small_raw(**changes) -> dict:
    """A spec mapping with every kind of continuous-loop variable (params, scale, initial errors, gains)."""
    raw = {"name": "test-sweep", "seed": 7, "n": 24, "chunk": 5, "condition": 2, "horizon": SHORT,
           "params": {"masses": {"dist": "uniform", "rel": 0.3}, "f_1": {"dist": "normal", "rel": 0.1}},
           "disturbance": {"scale": {"dist": "uniform", "low": 0.5, "high": 8.0}},
           "initial": {"tip": {"dist": "uniform", "abs": 0.01}, "heading": {"dist": "uniform", "abs": 0.03}},
           "gains": {"source": "default", "K_lambda": {"dist": "uniform", "rel": 0.2}}}
    raw.update(changes)
    return raw


@pytest.fixture
def small_spec():
    return spec_from_dict(small_raw())


def store_rows(folder) -> dict:
    """The store's rows as ``column -> list`` without the wall time (what two runs must agree on)."""
    table, info = read_table(folder)
    assert info["conflicts"] == 0
    cols = {}
    for c in table.column_names:
        if c == "wall_s":
            continue
        v = table.column(c).to_numpy(zero_copy_only=False)
        cols[c] = v
    return cols


def assert_same_rows(a: dict, b: dict) -> None:
    """Equal column sets and values, bit for bit (NaN equal to NaN)."""
    assert a.keys() == b.keys()
    for c in a:
        if a[c].dtype.kind == "f":
            assert np.array_equal(a[c], b[c], equal_nan=True), c
            assert np.array_equal(a[c].view(np.int64)[~np.isnan(a[c])], b[c].view(np.int64)[~np.isnan(b[c])]), c
        else:
            assert list(a[c]) == list(b[c]), c
