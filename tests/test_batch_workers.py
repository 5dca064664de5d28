"""The local cluster's worker processes allocate memory as a plain Python
process does and do not run Dask's stack profiler: the two costs that made a
fit take 1.4-1.6x the CPU inside a worker (identify.batch.engine
.LOCAL_CLUSTER_CONFIG).  If Dask renames a setting, the worker would quietly
pay them again; these tests say so."""

import os
import resource

import pytest

from identify.batch.engine import cluster_client

MB_ARRAYS = 200  # 1 MiB each: 256 pages, above glibc's fixed 128 KiB mmap threshold


def _fresh_arrays_faults() -> int:
    """Page faults of this thread while it makes and frees 200 1 MiB arrays,
    each written through (as a fit's temporaries are)."""
    import numpy as np
    np.ones(1 << 17)  # the first: glibc's dynamic mmap threshold rises past it when freed
    r0 = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    for _ in range(MB_ARRAYS):
        a = np.ones(1 << 17)
        del a
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - r0


def _worker_settings():
    import dask
    return {"trim": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
            "blas": os.environ.get("OPENBLAS_NUM_THREADS"),
            "profile": dask.config.get("distributed.worker.profile.enabled"),
            "faults": _fresh_arrays_faults()}


@pytest.fixture(scope="module")
def settings():
    if "MALLOC_TRIM_THRESHOLD_" in os.environ:
        pytest.skip("MALLOC_TRIM_THRESHOLD_ is set in this environment: the workers inherit it")
    with cluster_client(None, 2) as client:
        client.wait_for_workers(2)
        # Each as a task (the thread the fits run in), one per worker.
        futs = [client.submit(_worker_settings, pure=False, workers=[w], allow_other_workers=False)
                for w in client.scheduler_info()["workers"]]
        return [f.result() for f in futs]


def test_workers_keep_glibc_default_malloc(settings):
    # With Dask's MALLOC_TRIM_THRESHOLD_=65536 every 1 MiB array is a fresh
    # mmap: >= 256 faults each, 51,200 in all.  glibc's default reuses the heap.
    for s in settings:
        assert s["trim"] is None
        assert s["faults"] < MB_ARRAYS * 256 // 10, s


def test_workers_profiler_off_blas_single(settings):
    for s in settings:
        assert s["profile"] is False
        assert s["blas"] == "1"


def test_the_setting_matters():
    # The control: the same arrays under the setting Dask would give a worker
    # fault on every page (so the test above can tell the difference).
    import subprocess
    import sys
    code = ("import resource, numpy as np\n"
            f"r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt\n"
            f"for _ in range({MB_ARRAYS}):\n    a = np.ones(1 << 17); del a\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)\n")
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    faults = int(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                check=True).stdout)
    assert faults >= MB_ARRAYS * 256 * 0.9
