"""Benchmark: fitting blendshape weights to vertex frames (fxh_data.motion.fit.fit_weights) against
scipy's bounded least squares per frame (``scipy.optimize.lsq_linear`` on the frame's 3V × C
system, method ``bvls``: exact, the baseline) and a naive numpy fit (unbounded least squares of
all frames at once, then clipped to [0, 1]: fast and wrong wherever a bound is active).

The rig is SYNTHETIC: a random neutral of FLAME's 5,023 vertices (metres) and 52 random deltas of a
few mm, each overlapping the others (a mix of them plus its own part, as real shapes share
regions); the weights are uniform in [-0.3, 1.3] clipped to [0, 1] (about a fifth exactly 0, a
fifth exactly 1), decoded to float32 frames (``noise-free``) and with 1 mm Gaussian noise
(``noisy``). Each method's frames/s is the best of ``--repeat`` wall-clock runs; scipy runs on
``--scipy-frames`` of the frames (it is ~10³× slower) and its rate is theirs. Accuracy: the largest
|fitted − generated| weight on the noise-free frames, and on the noisy ones the largest difference
from scipy's optimum. ``--smooth`` also times the temporally smoothed fit.

    python benchmarks/bench_fit.py [--frames 2000] [--repeat 3] [--scipy-frames 20] [--smooth 0.1]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

from fxh_data.motion.fit import fit_weights  # noqa: E402
from fxh_data.motion.rig import Rig  # noqa: E402

VERTICES, CHANNELS = 5023, 52  # FLAME's vertex count; ARKit's 52 shapes
NOISE = 0.001  # metres


def synthetic_rig(seed: int = 0) -> Rig:
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 0.003, (CHANNELS, VERTICES, 3))
    deltas = base + 0.6 * np.einsum("cd,dvk->cvk", rng.uniform(0, 1, (CHANNELS, CHANNELS)) / CHANNELS, base)
    return Rig(names=tuple(f"shape{i:02d}" for i in range(CHANNELS)),
               neutral=rng.normal(0, 0.05, (VERTICES, 3)).astype(np.float32), deltas=deltas.astype(np.float32),
               faces=None, source="SYNTHETIC rig", sha256="")


def best(repeat: int, fn):
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return min(times), out


def scipy_fit(rig: Rig, frames: np.ndarray) -> np.ndarray:
    from scipy.optimize import lsq_linear

    a = rig.deltas.reshape(CHANNELS, -1).astype(np.float64).T
    offsets = frames.reshape(len(frames), -1).astype(np.float64) - rig.neutral.reshape(-1)
    return np.array([lsq_linear(a, r, bounds=(0, 1), method="bvls").x for r in offsets])


def naive_fit(rig: Rig, frames: np.ndarray) -> np.ndarray:
    a = rig.deltas.reshape(CHANNELS, -1).astype(np.float64).T
    offsets = frames.reshape(len(frames), -1).astype(np.float64) - rig.neutral.reshape(-1)
    return np.linalg.lstsq(a, offsets.T, rcond=None)[0].T.clip(0, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scipy-frames", type=int, default=20)
    ap.add_argument("--smooth", type=float, default=0.1)
    args = ap.parse_args()
    rig = synthetic_rig()
    rng = np.random.default_rng(1)
    weights = rng.uniform(-0.3, 1.3, (args.frames, CHANNELS)).clip(0, 1).astype(np.float32)
    clean = rig.decode(weights)
    noisy = (clean + rng.normal(0, NOISE, clean.shape)).astype(np.float32)
    print(f"machine: {machine()}; load average {os.getloadavg()[0]:.1f}")
    print(f"rig: SYNTHETIC, {CHANNELS} channels on {VERTICES} vertices; {args.frames} frames, "
          f"{(weights == 0).mean():.0%} weights at 0, {(weights == 1).mean():.0%} at 1")
    n = min(args.scipy_frames, args.frames)
    for label, frames in (("noise-free", clean), ("noisy", noisy)):
        t_fxh, fit = best(args.repeat, lambda f=frames: fit_weights(rig, f))
        t_scipy, reference = best(1, lambda f=frames: scipy_fit(rig, f[:n]))
        t_naive, naive = best(args.repeat, lambda f=frames: naive_fit(rig, f))
        truth = weights if label == "noise-free" else reference
        rows = [("fxh fit_weights", args.frames / t_fxh, np.abs(fit.weights[:len(truth)] - truth).max()),
                ("scipy lsq_linear per frame", n / t_scipy, np.abs(reference - weights[:n]).max()
                 if label == "noise-free" else 0.0),
                ("numpy lstsq then clip", args.frames / t_naive, np.abs(naive[:len(truth)] - truth).max())]
        print(f"{label}: residual mean {fit.residual.mean() * 1e3:.4f} mm")
        for name, rate, error in rows:
            vs = "" if name.startswith("fxh") else f"  (fxh / this: {rows[0][1] / rate:.1f}x)"
            print(f"  {name:28s} {rate:10.0f} frames/s  max |w error| {error:.1e}{vs}")
    if args.smooth:
        t_smooth, fit = best(args.repeat, lambda: fit_weights(rig, noisy, smooth=args.smooth))
        print(f"noisy, smooth {args.smooth:g}: {args.frames / t_smooth:.0f} frames/s, {fit.sweeps} sweeps "
              f"({'converged' if fit.converged else 'NOT converged'}), "
              f"residual mean {fit.residual.mean() * 1e3:.4f} mm")


if __name__ == "__main__":
    main()
