"""How many threads numpy's BLAS (OpenBLAS) runs, set for a block of code: ``blas_threads(n)``.

A FLAME fit (fxh_data.motion.flame.fit_flame) is many small products and solves; OpenBLAS's
threads gain nothing on them and, on a machine whose cores are busy (other processes, or prepare's
``--jobs`` workers), spin waiting for each other: benchmarks/bench_blas_threads.py measures the fit
with OpenBLAS's default (one thread per core) against one thread.

``blas_threads`` sets the count through OpenBLAS's own ``openblas_set_num_threads`` (under the
symbol prefix and suffix of the build: numpy's wheels bundle ``scipy_openblas64_``, whose
functions are ``scipy_openblas_set_num_threads64_``), found among the shared libraries this
process has mapped (``/proc/self/maps``, as threadpoolctl finds them), and restores the count it
found on leaving. Where numpy's BLAS is no OpenBLAS (MKL, Accelerate) or the platform has no
``/proc/self/maps``, it changes nothing.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Iterator
from contextlib import contextmanager

MAPS = "/proc/self/maps"  # Linux: the files this process has mapped, one a line, the path last
_SYMBOLS = (("openblas_set_num_threads", "openblas_get_num_threads"),  # (set, get) as OpenBLAS builds name them
            ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
            ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
            ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"))


def _openblas() -> list[tuple[ctypes._CFuncPtr, ctypes._CFuncPtr]]:
    """(set, get) of every OpenBLAS this process has loaded (numpy's, and scipy's where it bundles its own)."""
    import numpy  # noqa: F401  (loads numpy's BLAS, the one that matters)

    try:
        with open(MAPS) as f:
            paths = sorted({line.split(maxsplit=5)[5].strip() for line in f if line.count(" ") >= 5
                            and "openblas" in os.path.basename(line.rstrip()).lower()})
    except OSError:
        return []
    found = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)  # already loaded: the same handle, nothing new runs
        except OSError:
            continue
        for set_name, get_name in _SYMBOLS:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                setter, getter = getattr(lib, set_name), getattr(lib, get_name)
                setter.argtypes, setter.restype = [ctypes.c_int], None
                getter.argtypes, getter.restype = [], ctypes.c_int
                found.append((setter, getter))
                break
    return found


@contextmanager
def blas_threads(n: int) -> Iterator[int]:
    """Run the block with OpenBLAS on ``n`` ≥ 1 threads; yields how many OpenBLAS libraries it set
    (0: none found, nothing changed). The counts found are restored on leaving."""
    libs = _openblas()
    before = [get() for _, get in libs]
    for setter, _ in libs:
        setter(n)
    try:
        yield len(libs)
    finally:
        for (setter, _), count in zip(libs, before, strict=True):
            setter(count)


def threads_now() -> list[int]:
    """The thread count of each OpenBLAS this process has loaded (what ``blas_threads`` changes)."""
    return [get() for _, get in _openblas()]
