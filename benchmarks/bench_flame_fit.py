"""Benchmark: fitting FLAME parameters to vertices (fxh_data.motion.flame.fit_flame) against
``scipy.optimize.least_squares`` per frame on the same forward pass (its default 'trf' method and
2-point Jacobian, each frame started from the previous frame's solution: what one writes without
fxh), on 5,023-vertex frames of a SYNTHETIC FLAME-format model (random bases of FLAME's real
shapes; the model is licence-gated) driven by smooth parameter curves, like a speech animation's.

Per representation: frames/s of each, by this process' CPU time and by wall time (of the whole
fit, fxh's including its one-off sums over the model's vertices per expression count; the baseline
on the first ``--baseline-frames`` frames only, it is slow), the ratio (CPU), and each one's
largest parameter error and largest residual (metres RMS over the vertices). BLAS threads as the environment sets them
(``OPENBLAS_NUM_THREADS``: printed).

    python benchmarks/bench_flame_fit.py [--frames 64] [--baseline-frames 4]
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import tempfile
import time

import numpy as np
import scipy.optimize
import scipy.sparse

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

from fxh_data.motion.flame import FLAME_VERTICES, fit_flame, load_flame  # noqa: E402
from fxh_data.motion.representation import FLAME_JOINTS, Representation  # noqa: E402

CASES = ((100, ("global", "jaw")), (50, FLAME_JOINTS))  # ARTalk's 106 numbers; 50 + every joint


def synthetic_model(path: str, seed: int = 0) -> None:
    """A SYNTHETIC FLAME-format model file (not FLAME): FLAME's arrays and shapes, random bases."""
    rng = np.random.default_rng(seed)
    v = FLAME_VERTICES
    region = np.zeros(v, dtype=int)
    region[:2000], region[2000:2100], region[2100:2200], region[2200:3500] = 1, 3, 4, 2
    weights = np.zeros((v, 5))
    weights[np.arange(v), region] = rng.uniform(0.5, 1.0, v)
    weights[np.arange(v), np.array([0, 0, 1, 1, 1])[region]] += rng.uniform(0.0, 0.5, v)
    weights /= weights.sum(axis=1, keepdims=True)
    regressor = np.zeros((5, v))
    for j in range(5):
        regressor[j, rng.choice(np.flatnonzero(region == j), 24, replace=False)] = rng.dirichlet(np.ones(24))
    model = {"v_template": rng.normal(0, 0.05, (v, 3)), "shapedirs": rng.normal(0, 1e-3, (v, 3, 400)),
             "posedirs": rng.normal(0, 1e-3, (v, 3, 36)), "J_regressor": scipy.sparse.csc_matrix(regressor),
             "weights": weights, "kintree_table": np.array([[2 ** 32 - 1, 0, 1, 1, 1], [0, 1, 2, 3, 4]]),
             "f": rng.integers(0, v, (9976, 3))}
    with open(path, "wb") as f:
        pickle.dump(model, f, protocol=2)


def smooth_params(representation: Representation, frames: int, seed: int = 1) -> np.ndarray:
    """Smooth curves: expression within ±1.5, rotations within ±0.3 rad."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / 25.0
    freq, phase = rng.uniform(0.3, 3.0, (1, representation.width)), rng.uniform(0, 2 * np.pi, (1, representation.width))
    amplitude = np.where(np.arange(representation.width) < representation.exp, 1.5, 0.3)
    return amplitude * np.sin(2 * np.pi * freq * t + phase)


def baseline(model, vertices: np.ndarray, representation: Representation) -> np.ndarray:
    """scipy.optimize.least_squares per frame, from the previous frame's solution."""
    out, x = np.zeros((len(vertices), representation.width)), np.zeros(representation.width)
    for i, target in enumerate(vertices):
        def residual(p, target=target):
            return (model.decode(p[None], representation)[0] - target).ravel()
        x = scipy.optimize.least_squares(residual, x, xtol=1e-12, ftol=1e-12, gtol=1e-12).x
        out[i] = x
    return out


def rms(model, params, vertices, representation) -> np.ndarray:
    got = model.decode(params, representation)
    return np.sqrt(((got - vertices) ** 2).sum(axis=2).mean(axis=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--baseline-frames", type=int, default=4)
    args = ap.parse_args()
    print(f"machine: {machine()}; OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    with tempfile.TemporaryDirectory() as tmp:
        synthetic_model(os.path.join(tmp, "flame2023.pkl"))
        model = load_flame(os.path.join(tmp, "flame2023.pkl"))
    print(f"{'exp, pose joints':<44} {'fxh f/s cpu (wall)':>19} {'scipy f/s cpu (wall)':>21} {'ratio':>6} "
          f"{'fxh err':>8} {'scipy err':>9} {'fxh res m':>9} {'scipy res m':>11}")
    for exp, joints in CASES:
        representation = Representation.flame("2023", exp, joints)
        params = smooth_params(representation, args.frames)
        vertices = model.decode(params, representation)
        wall, cpu = time.perf_counter(), time.process_time()
        fit = fit_flame(model, vertices, representation)
        ours = args.frames / (time.process_time() - cpu), args.frames / (time.perf_counter() - wall)
        few = slice(0, args.baseline_frames)
        wall, cpu = time.perf_counter(), time.process_time()
        theirs_params = baseline(model, vertices[few], representation)
        theirs = args.baseline_frames / (time.process_time() - cpu), args.baseline_frames / (time.perf_counter() - wall)
        label = f"exp {exp}, {'+'.join(joints)}"
        print(f"{label:<44} {ours[0]:>10.1f} ({ours[1]:>6.1f}) {theirs[0]:>12.2f} ({theirs[1]:>6.2f}) "
              f"{ours[0] / theirs[0]:>6.0f} {np.abs(fit.params - params).max():>8.1e} "
              f"{np.abs(theirs_params - params[few]).max():>9.1e} {fit.residual.max():>9.1e} "
              f"{rms(model, theirs_params, vertices[few], representation).max():>11.1e}")


if __name__ == "__main__":
    main()
