"""Benchmark: FaceXHuBERT's mean face vertex error, fxh's exact surface distance (fxh-eval's)
against MeshLab's filter (pymeshlab, the authors' tool) and open3d's raycasting scene (Embree, the
library alternative), same machine, same run, on the real BIWI topology (23,370 vertices, 46,068
triangles) placed as the synthetic corpus places it: scaled ~190 into millimetres.

Each ground-truth frame gets predictions that miss it by a smooth field of a few millimetres plus
noise. Timed, each over all frames in turn, as fxh-eval goes through a sequence, in ``--rounds``
rounds (the median per frame is reported, so that a noisy neighbour on the machine moves no
ratio; and the best round's, as ``timeit`` reports, since noise only ever adds time):
(1) one prediction per ground-truth frame: pymeshlab's filter; open3d's scene built for the frame
    and queried; fxh's hierarchy (built once for the topology) refitted to the frame and queried;
(2) as fxh-eval scores a sequence: ``--predictions`` predictions per ground-truth frame (the model
    and its two baselines: 3), one fit serving them all, per predicted frame.
Then the agreement on every vertex, in units of the frame's radius R. open3d's scene is float32:
its distance is taken to the triangle it picks, in float64. Needs the ``bench`` extra (open3d
also needs the system's libusb-1.0).

    python benchmarks/bench_eval.py [--frames 10] [--predictions 3] [--rounds 5]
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

from fxh_model.evaluation.surface import SurfaceDistance  # noqa: E402

MILLIMETRES = 190.0  # the synthetic corpus' scale from the unit-area topology (fxh_data.prepare.synth)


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


def open3d_distances(points: np.ndarray, frame: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N,) distances to the surface of the (V, 3) frame by open3d's scene (float32), built for
    the frame and centred on its mean, from the closest points it returns."""
    import open3d as o3d

    centre = frame.mean(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((frame - centre).astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    closest = scene.compute_closest_points(o3d.core.Tensor((points - centre).astype(np.float32)))["points"].numpy()
    return np.linalg.norm(points - centre - closest, axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--predictions", type=int, default=3, help="predictions per ground-truth frame in (2)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds over all frames; the median is reported")
    args = ap.parse_args()
    import numba

    from fxh_model.evaluation import metrics

    gt, preds, faces = frames_and_predictions(args.frames, args.predictions)
    print(f"machine: {machine()}; numba {version('numba')} ({numba.get_num_threads()} threads); "
          f"pymeshlab {version('pymeshlab')}; open3d {version('open3d')}")
    print(f"data: the real BIWI topology ({gt.shape[1]} vertices, {len(faces)} triangles) in mm, {args.frames} "
          f"ground-truth frames; predictions off by a smooth field of a few mm plus 0.1 mm noise")
    start = time.perf_counter()
    surface = SurfaceDistance(gt[0], faces)  # once per topology (fxh-eval: once per evaluation)
    surface.distances(gt[0], preds[0, 0])
    print(f"fxh's hierarchy: built and first used (compiled or loaded from numba's cache) in "
          f"{time.perf_counter() - start:.2f} s, once per process")
    open3d_distances(preds[0, 0], gt[0], faces)  # open3d's first call loads its libraries
    metrics.meshlab_surface_distances(preds[0, 0], gt[0], faces)
    methods = {
        # open3d before pymeshlab: its worker threads may spin on after it returns
        "open3d": lambda t: open3d_distances(preds[0, t], gt[t], faces),
        "meshlab": lambda t: metrics.meshlab_surface_distances(preds[0, t], gt[t], faces),
        "fxh": lambda t: surface.distances(gt[t], preds[0, t]),
        "shared": lambda t: metrics.mean_face_vertex_errors([p[t:t + 1] for p in preds], gt[t:t + 1], surface),
    }
    rounds = {name: [] for name in methods}  # (wall, CPU) seconds per frame, one entry a round
    for _ in range(args.rounds):
        for name, method in methods.items():
            start = np.array([time.perf_counter(), time.process_time()])
            for t in range(args.frames):
                method(t)
            rounds[name].append((np.array([time.perf_counter(), time.process_time()]) - start) / args.frames)
    spent = {name: np.median(np.array(r), axis=0) for name, r in rounds.items()}
    worst = {"meshlab": 0.0, "open3d": 0.0}
    outliers = 0
    for t in range(args.frames):
        exact, reference, library = methods["fxh"](t), methods["meshlab"](t), methods["open3d"](t)
        radius = np.linalg.norm(gt[t] - gt[t].mean(0), axis=1).max()
        for name, other in (("meshlab", reference), ("open3d", library)):
            worst[name] = max(worst[name], float(np.abs(exact - other).max() / radius))
        outliers += int((np.abs(exact - reference) / radius > 1e-7).sum())
    per_frame = {name: spent[name] for name in ("meshlab", "open3d", "fxh")}
    shared = spent["shared"] / args.predictions
    meshlab = per_frame["meshlab"]
    print(f"median of {args.rounds} rounds over the {args.frames} frames:")
    print("(1) seconds per frame, wall (CPU): "
          + ", ".join(f"{n} {s[0]:.4f} s ({s[1]:.4f} s)" for n, s in per_frame.items())
          + f"; pymeshlab / fxh = {meshlab[0] / per_frame['fxh'][0]:.1f}x ({meshlab[1] / per_frame['fxh'][1]:.1f}x), "
          f"pymeshlab / open3d = {meshlab[0] / per_frame['open3d'][0]:.1f}x")
    print(f"(2) {args.predictions} predictions per ground-truth frame, one fit: fxh {shared[0]:.4f} s "
          f"({shared[1]:.4f} s) per predicted frame; pymeshlab / fxh = {meshlab[0] / shared[0]:.1f}x "
          f"({meshlab[1] / shared[1]:.1f}x)")
    best = {name: min(wall for wall, _ in rounds[name]) for name in rounds}
    print(f"best of {args.rounds} rounds, wall: pymeshlab / fxh = {best['meshlab'] / best['fxh']:.1f}x (1), "
          f"{best['meshlab'] / (best['shared'] / args.predictions):.1f}x (2)")
    print(f"agreement: |fxh - pymeshlab| <= 1e-7 R on all but {outliers} of {args.frames * gt.shape[1]} vertices "
          f"(where MeshLab's search misses the closest triangle), largest {worst['meshlab']:.2g} R; "
          f"|fxh - open3d| <= {worst['open3d']:.2g} R (open3d's float32); R: the frame's radius, {radius:.4g} mm")


if __name__ == "__main__":
    main()
