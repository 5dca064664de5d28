"""identify.blas: BLAS held to one thread during a fit, restored after."""

import numpy as np

from identify.blas import _loaded_openblas, single_threaded_blas


def test_one_thread_inside_and_the_previous_count_after():
    np.ones((64, 64)) @ np.ones((64, 64))   # OpenBLAS loaded (numpy's wheel ships it)
    libs = _loaded_openblas()
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]["name"]
    if "openblas" in blas.lower():
        assert libs, f"numpy is built with {blas} but no OpenBLAS thread control was found"
    before = [get() for _, get in libs]
    with single_threaded_blas():
        assert all(get() == 1 for _, get in libs)
        # BLAS still computes inside (one thread, same result).
        a = np.arange(12.0).reshape(3, 4)
        np.testing.assert_array_equal(a @ a.T, np.einsum("ij,kj->ik", a, a))
    assert [get() for _, get in libs] == before


def test_restored_when_the_block_raises():
    libs = _loaded_openblas()
    before = [get() for _, get in libs]
    try:
        with single_threaded_blas():
            raise KeyError("x")
    except KeyError:
        pass
    assert [get() for _, get in libs] == before
