"""Every executor gives the same store: local threads, a process pool, any Executor, Dask on a LocalCluster."""

from concurrent.futures import ThreadPoolExecutor

import pytest

from casmm.errors import ConfigError
from casmm.sweep import run_sweep, spec_from_dict
from tests.sweep.conftest import assert_same_rows, small_raw, store_rows


@pytest.fixture(scope="module")
def spec():
    return spec_from_dict(small_raw(n=12, chunk=4))


@pytest.fixture(scope="module")
def reference(spec, tmp_path_factory):
    out = tmp_path_factory.mktemp("local1")
    run_sweep(spec, out, executor="local", workers=1)
    return store_rows(out)


def test_local_threads_and_an_executor_match(spec, reference, tmp_path):
    run_sweep(spec, tmp_path / "t2", executor="local", workers=2)      # the batch map on 2 threads
    assert_same_rows(reference, store_rows(tmp_path / "t2"))
    with ThreadPoolExecutor(2) as ex:
        s = run_sweep(spec, tmp_path / "ex", executor=ex)
    assert s.executor == "ThreadPoolExecutor" and s.chunks == 3
    assert_same_rows(reference, store_rows(tmp_path / "ex"))


def test_process_pool_matches(spec, reference, tmp_path):
    run_sweep(spec, tmp_path, executor="process", workers=2)
    assert_same_rows(reference, store_rows(tmp_path))


def test_dask_local_cluster_matches(spec, reference, tmp_path):
    pytest.importorskip("distributed")
    lines = []
    s = run_sweep(spec, tmp_path, executor="dask", workers=2, progress=lines.append)
    assert s.computed == 12 and any(line.startswith("dask: 2 workers") for line in lines)
    assert any("[12/12 runs]" in line for line in lines)
    assert_same_rows(reference, store_rows(tmp_path))
    # a Client the caller made (here: worker threads in this process, CasADi releases the GIL)
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        s = run_sweep(spec, tmp_path / "client", executor=client)
        assert s.executor == "dask" and client.status == "running"
    assert_same_rows(reference, store_rows(tmp_path / "client"))


def test_bad_executor_options(spec, tmp_path):
    with pytest.raises(ConfigError, match="executor"):
        run_sweep(spec, tmp_path, executor="slurm")
    with pytest.raises(ConfigError, match="address"):
        run_sweep(spec, tmp_path, executor="local", address="tcp://x:1")
    with pytest.raises(ConfigError, match="workers"):
        run_sweep(spec, tmp_path, workers=0)
