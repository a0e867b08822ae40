"""Benchmark: a FLAME fit (fxh_data.motion.flame.fit_flame, as ``fxh-data fit --flame`` runs it)
with OpenBLAS on the threads it starts with (``OPENBLAS_NUM_THREADS``, else one per core) against
one BLAS thread (``threadpoolctl.threadpool_limits(1, user_api='blas')``, what the CLI does), in one
process, alternating, on 5,023-vertex frames of a SYNTHETIC FLAME-format model
(benchmarks/bench_flame_fit.py's: random bases of FLAME's real shapes; the model is
licence-gated), ARTalk's representation (exp 100, global + jaw).

Prints the machine, its load average, and per round each setting's CPU seconds (this process,
all its threads) and wall seconds, and the ratios (as found / one thread); the parameters fitted
must agree. Threads that spin waiting for a busy core show as CPU time without progress.

    python benchmarks/bench_blas_threads.py [--frames 32] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from contextlib import nullcontext

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_flame_fit import smooth_params, synthetic_model  # noqa: E402
from bench_prepare import machine  # noqa: E402
from threadpoolctl import threadpool_info, threadpool_limits  # noqa: E402

from fxh_data.motion.flame import fit_flame, load_flame  # noqa: E402
from fxh_data.motion.representation import Representation  # noqa: E402


def timed(model, vertices, representation, limit) -> tuple[float, float, np.ndarray]:
    """(CPU s, wall s, params) of one fit, under ``limit`` (a context)."""
    with limit:
        wall, cpu = time.perf_counter(), time.process_time()
        fit = fit_flame(model, vertices, representation)
        return time.process_time() - cpu, time.perf_counter() - wall, fit.params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    found = [(p["internal_api"], p["num_threads"]) for p in threadpool_info() if p["user_api"] == "blas"]
    print(f"machine: {machine()}; load average {os.getloadavg()[0]:.1f}; OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}; BLAS threads found: {found or 'no BLAS'}")
    with tempfile.TemporaryDirectory() as tmp:
        synthetic_model(os.path.join(tmp, "flame2023.pkl"))
        model = load_flame(os.path.join(tmp, "flame2023.pkl"))
    representation = Representation.flame("2023", 100)
    vertices = model.decode(smooth_params(representation, args.frames), representation)
    fit_flame(model, vertices[:2], representation)  # the one-off sums over the model's vertices, not timed
    print(f"{'round':<6} {'as found cpu s (wall)':>22} {'1 thread cpu s (wall)':>22} {'cpu ratio':>9} "
          f"{'wall ratio':>10}")
    for i in range(args.rounds):
        cpu_a, wall_a, params_a = timed(model, vertices, representation, nullcontext())
        cpu_1, wall_1, params_1 = timed(model, vertices, representation, threadpool_limits(1, user_api="blas"))
        assert np.abs(params_a - params_1).max() < 1e-5
        print(f"{i:<6} {cpu_a:>13.2f} ({wall_a:>6.2f}) {cpu_1:>13.2f} ({wall_1:>6.2f}) {cpu_a / cpu_1:>9.1f} "
              f"{wall_a / wall_1:>10.1f}")


if __name__ == "__main__":
    main()
