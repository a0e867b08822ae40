"""fxh_data/blas.py: OpenBLAS's thread count set for a block and restored after."""

import pytest

from fxh_data.blas import blas_threads, threads_now


def test_blas_threads_sets_and_restores_the_count():
    before = threads_now()
    if not before:
        pytest.skip("numpy's BLAS here is no OpenBLAS: blas_threads changes nothing")
    with blas_threads(2):
        assert threads_now() == [2] * len(before)
        with blas_threads(1) as count:
            assert count == len(before) and threads_now() == [1] * count
        assert threads_now() == [2] * len(before)
    assert threads_now() == before
    with pytest.raises(KeyError), blas_threads(1):  # restored when the block raises too
        raise KeyError("x")
    assert threads_now() == before
