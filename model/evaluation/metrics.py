"""Evaluation metrics (docs/facts.md §6). Arrays: (T, V, 3) float, any consistent units.

- MVE: mean over all vertices of all frames of ‖x̂ − x‖₂ (FaceDiffuser).
- LVE: per frame, the maximum over lip vertices of the *squared* L2 error; the mean over all
  frames pooled over sequences (CodeTalker ``cal_metric.py``).
- FDD: per sequence, for each upper-face vertex the population std over time of ‖x_t − template‖²,
  averaged over those vertices; D(gt) − D(pred), signed; mean over sequences (CodeTalker).
- Mean face vertex error (FaceXHuBERT): per frame, the mean over predicted vertices of the
  unsigned distance to the ground-truth *surface* (MeshLab's distance from a reference mesh),
  mean over frames, then over sequences.

Surface distances are exact (float64, up to rounding), from ``fxh_model.evaluation.surface``: one bounding
volume hierarchy per topology, refitted to each ground-truth frame. ``meshlab_surface_distances``
is MeshLab's filter as the authors used it, the reference the tests hold fxh to: it returns
float32 and its search misses the closest triangle at a few vertices a frame (too large there by
up to ~1e-3 of the face's radius), so the two means differ by up to ~1e-5 relative
(benchmarks/bench_eval.py, tests/test_eval.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fxh_model.evaluation.surface import SurfaceDistance


def vertex_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(T, V) Euclidean distances."""
    return np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(gt, np.float64), axis=-1)


def lve_per_frame(pred: np.ndarray, gt: np.ndarray, lips: np.ndarray) -> np.ndarray:
    """(T,) max over lip vertices of the squared L2 error."""
    d = np.asarray(pred, np.float64)[:, lips] - np.asarray(gt, np.float64)[:, lips]
    return (d ** 2).sum(-1).max(-1)


def dynamism(seq: np.ndarray, template: np.ndarray, upper: np.ndarray) -> float:
    """Mean over upper-face vertices of the population std over time of ‖x_t − template‖²."""
    d = ((np.asarray(seq, np.float64)[:, upper] - np.asarray(template, np.float64)[upper]) ** 2).sum(-1)
    return float(d.std(axis=0).mean())


def fdd(pred: np.ndarray, gt: np.ndarray, template: np.ndarray, upper: np.ndarray) -> float:
    """D(gt) − D(pred) for one sequence (signed)."""
    return dynamism(gt, template, upper) - dynamism(pred, template, upper)


def meshlab_surface_distances(points: np.ndarray, gt_frame: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) unsigned distance of each of the (V, 3) points to the (V, 3) ground-truth frame's
    surface, by MeshLab's 'distance from another mesh' filter (pymeshlab 2025.x name): the
    reference implementation, as the FaceXHuBERT authors computed it. Its results are float32."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(gt_frame, np.float64), face_matrix=np.asarray(faces, np.int32)))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, np.float64), face_matrix=np.asarray(faces, np.int32)))
    ms.compute_scalar_by_distance_from_another_mesh_per_vertex(measuremesh=1, refmesh=0, signeddist=False)
    return np.abs(ms.mesh(1).vertex_scalar_array())


def mean_face_vertex_errors(preds: Sequence[np.ndarray], gt: np.ndarray, surface: SurfaceDistance) -> list[float]:
    """One sequence, scored for several (T, V, 3) predictions of its (T, V, 3) ground truth on
    ``surface`` (the topology's): for each, the mean over frames of the mean distance of its
    vertices to the ground truth's surface. Each ground-truth frame is fitted once and measures
    every prediction."""
    per_frame = np.empty((len(preds), len(gt)))
    for t, frame in enumerate(gt):
        d = surface.distances(frame, np.concatenate([p[t] for p in preds]))
        per_frame[:, t] = d.reshape(len(preds), -1).mean(1)
    return per_frame.mean(1).tolist()
