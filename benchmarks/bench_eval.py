"""Benchmark: FaceXHuBERT's mean face vertex error, open3d (fxh-eval's) against pymeshlab (the
authors' MeshLab filter), same machine, same run, on the real BIWI topology (23,370 vertices,
46,068 triangles) placed as the synthetic corpus places it: scaled ~190 into millimetres.

Each ground-truth frame gets predictions that miss it by a smooth field of a few millimetres plus
noise. Timed, interleaved frame by frame:
(1) one prediction per ground-truth frame: pymeshlab's filter against open3d's scene (built for
    the frame) and query, with the float64 distance to the chosen triangle;
(2) as fxh-eval scores a sequence: ``--predictions`` predictions per ground-truth frame (the model
    and its two baselines: 3), one open3d scene serving them all, per predicted frame.
Then the agreement of the two on every vertex, in units of the frame's radius R.

    python benchmarks/bench_eval.py [--frames 10] [--predictions 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from importlib.metadata import version

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

MILLIMETRES = 190.0  # the synthetic corpus' scale from the unit-area topology (fxh_data.synth)


def frames_and_predictions(frames: int, predictions: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, V, 3) ground truth in mm, (P, T, V, 3) predictions, (F, 3) triangles."""
    from fxh_data.assets import biwi_topology

    topo, faces = biwi_topology()
    rng = np.random.default_rng(seed)
    face = topo * np.array([1.0, -1.0, -1.0]) * MILLIMETRES + rng.normal(0.0, 15.0, 3)

    def smooth_field(amplitude_mm: float) -> np.ndarray:
        """Eight Gaussian bumps ~19 mm wide, each shifting vertices by ~amplitude_mm."""
        field = np.zeros_like(face)
        for centre in face[rng.choice(len(face), 8)]:
            weight = np.exp(-((face - centre) ** 2).sum(-1) / (2 * (0.1 * MILLIMETRES) ** 2))
            field += weight[:, None] * rng.normal(0.0, amplitude_mm, 3)
        return field

    gt = np.stack([face + smooth_field(2.0) for _ in range(frames)])
    preds = np.stack([gt + np.stack([smooth_field(1.5) + rng.normal(0.0, 0.1, face.shape) for _ in range(frames)])
                      for _ in range(predictions)])
    return gt, preds, faces


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--predictions", type=int, default=3, help="predictions per ground-truth frame in (2)")
    args = ap.parse_args()
    from fxh_model import metrics

    gt, preds, faces = frames_and_predictions(args.frames, args.predictions)
    print(f"machine: {machine()}; open3d {version('open3d')}; pymeshlab {version('pymeshlab')}")
    print(f"data: the real BIWI topology ({gt.shape[1]} vertices, {len(faces)} triangles) in mm, {args.frames} "
          f"ground-truth frames; predictions off by a smooth field of a few mm plus 0.1 mm noise")
    metrics.GroundTruthSurface(gt[0], faces).distances(preds[0, 0])  # open3d's first call loads its libraries
    metrics.meshlab_surface_distances(preds[0, 0], gt[0], faces)
    spent = {name: np.zeros(2) for name in ("meshlab", "open3d", "shared")}  # wall, CPU seconds

    def timed(name, f, *a):
        start = np.array([time.perf_counter(), time.process_time()])
        out = f(*a)
        spent[name] += np.array([time.perf_counter(), time.process_time()]) - start
        return out

    worst, outliers = 0.0, 0
    for t in range(args.frames):
        reference = timed("meshlab", metrics.meshlab_surface_distances, preds[0, t], gt[t], faces)
        fast = timed("open3d", lambda frame, points: metrics.GroundTruthSurface(frame, faces).distances(points),
                     gt[t], preds[0, t])
        timed("shared", metrics.mean_face_vertex_errors, [p[t:t + 1] for p in preds], gt[t:t + 1], faces)
        radius = np.linalg.norm(gt[t] - gt[t].mean(0), axis=1).max()
        gap = np.abs(fast - reference) / radius
        worst = max(worst, float(gap.max()))
        outliers += int((gap > 1e-7).sum())
    meshlab, open3d = spent["meshlab"] / args.frames, spent["open3d"] / args.frames
    shared = spent["shared"] / (args.frames * args.predictions)
    print(f"(1) seconds per frame, wall (CPU): pymeshlab {meshlab[0]:.4f} s ({meshlab[1]:.4f} s), open3d "
          f"{open3d[0]:.4f} s ({open3d[1]:.4f} s); pymeshlab / open3d = {meshlab[0] / open3d[0]:.1f}x "
          f"({meshlab[1] / open3d[1]:.1f}x)")
    print(f"(2) {args.predictions} predictions per ground-truth frame, one scene: open3d {shared[0]:.4f} s "
          f"({shared[1]:.4f} s) per predicted frame; pymeshlab / open3d = {meshlab[0] / shared[0]:.1f}x "
          f"({meshlab[1] / shared[1]:.1f}x)")
    print(f"agreement: |open3d - pymeshlab| <= 1e-7 R on all but {outliers} of {args.frames * gt.shape[1]} vertices; "
          f"largest {worst:.2g} R (R: the frame's radius, {radius:.4g} mm)")


if __name__ == "__main__":
    main()
