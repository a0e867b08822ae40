"""Evaluation metrics (FACTS.md §6). Arrays: (T, V, 3) float, any consistent units.

- MVE: mean over all vertices of all frames of ‖x̂ − x‖₂ (FaceDiffuser).
- LVE: per frame, the maximum over lip vertices of the *squared* L2 error; the mean over all
  frames pooled over sequences (CodeTalker ``cal_metric.py``).
- FDD: per sequence, for each upper-face vertex the population std over time of ‖x_t − template‖²,
  averaged over those vertices; D(gt) − D(pred), signed; mean over sequences (CodeTalker).
- Mean face vertex error (FaceXHuBERT): per frame, the mean over predicted vertices of the
  unsigned distance to the ground-truth *surface* (MeshLab's distance from a reference mesh),
  mean over frames, then over sequences.

Surface distances come from open3d's raycasting scene (an Embree BVH, float32 only), one per
ground-truth frame, centred on that frame's mean so that float32 keeps its precision wherever
the corpus puts the face: the scene picks each point's closest triangle, and the distance to that
triangle is then computed in float64. The result is exact but where two triangles are closer to
a tie than float32 can tell; it is then too large by at most ``SURFACE_TOLERANCE`` × R, R the
largest distance from the frame's mean of its vertices and the points (R ≈ 110 mm on a raw BIWI
face: at most 5e-5 mm; measured at most 2e-6 mm). ``meshlab_surface_distances`` is MeshLab's
filter, as the authors used it: the reference the tests hold open3d to. MeshLab returns float32
and misses the closest triangle at a few vertices a frame (too large there by up to ~1e-3 R), so
the two means differ by up to ~1e-5 relative (benchmarks/bench_eval.py, tests/test_eval.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# Bound on (open3d's distance − the exact one) / R (module docstring): 8 float32 unit roundoffs
# (2^-24 each), a margin over the error of the float32 comparison that can pick the farther of two
# near-tied triangles; the worst measured is 0.7 roundoff (tests/test_eval.py checks the bound).
SURFACE_TOLERANCE = 2.0 ** -21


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


def point_triangle_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N,) float64 distance of each of the (N, 3) ``points`` to its own triangle (a, b, c), each
    corner (N, 3): the distance to the plane where the point projects inside the triangle, else
    to the nearest of its three edges (so a degenerate triangle is its longest edge)."""
    p, a, b, c = (np.asarray(x, np.float64) for x in (points, a, b, c))
    ab, ac, ap = b - a, c - a, p - a
    normal = np.cross(ab, ac)
    area2 = (normal * normal).sum(-1)  # (2 × area)²
    with np.errstate(divide="ignore", invalid="ignore"):  # degenerate triangles: nan, so never "inside"
        # barycentric weights of the projection of p, from the signed areas it makes with the edges
        w_b = (np.cross(ap, ac) * normal).sum(-1) / area2
        w_c = (np.cross(ab, ap) * normal).sum(-1) / area2
        inside = (w_b >= 0) & (w_c >= 0) & (w_b + w_c <= 1)
        plane = np.abs((ap * normal).sum(-1)) / np.sqrt(area2)
    edges = np.minimum(np.minimum(_segment_distances(p, a, b), _segment_distances(p, b, c)),
                       _segment_distances(p, c, a))
    return np.where(inside, plane, edges)


def _segment_distances(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to its segment a–b (all (N, 3) float64)."""
    ab = b - a
    length2 = (ab * ab).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):  # a zero-length segment is its point
        t = np.clip(np.nan_to_num(((p - a) * ab).sum(-1) / length2), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)


def _open3d():
    try:
        import open3d
    except ImportError as exc:  # open3d also fails to import without the system's libusb-1.0
        raise ImportError(f"the surface metric needs open3d, which cannot be imported ({exc}): pip install "
                          "'fxh[eval]' (on Debian/Ubuntu also apt-get install libusb-1.0-0), "
                          "or skip the metric with --no-surface") from None
    return open3d


class GroundTruthSurface:
    """One ground-truth frame's surface, ready for distance queries: (V, 3) vertices in any units,
    (F, 3) triangles."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        o3d = _open3d()
        vertices = np.asarray(vertices, np.float64)
        self._centre = vertices.mean(0)
        self._vertices = vertices - self._centre
        self._faces = np.asarray(faces, np.int64)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(self._vertices.astype(np.float32)),
                                  o3d.core.Tensor(self._faces.astype(np.uint32)))

    def distances(self, points: np.ndarray) -> np.ndarray:
        """(N,) float64 unsigned distance of each of the (N, 3) points to the surface."""
        o3d = _open3d()
        p = np.asarray(points, np.float64) - self._centre
        query = o3d.core.Tensor(np.ascontiguousarray(p, np.float32))
        closest = self._faces[self._scene.compute_closest_points(query)["primitive_ids"].numpy()]
        v = self._vertices
        return point_triangle_distances(p, v[closest[:, 0]], v[closest[:, 1]], v[closest[:, 2]])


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


def mean_face_vertex_errors(preds: Sequence[np.ndarray], gt: np.ndarray, faces: np.ndarray) -> list[float]:
    """One sequence, scored for several (T, V, 3) predictions of its (T, V, 3) ground truth: for
    each, the mean over frames of the mean surface distance of its vertices. Each ground-truth
    frame's scene is built once and serves every prediction."""
    per_frame = np.empty((len(preds), len(gt)))
    for t, frame in enumerate(gt):
        d = GroundTruthSurface(frame, faces).distances(np.concatenate([p[t] for p in preds]))
        per_frame[:, t] = d.reshape(len(preds), -1).mean(1)
    return per_frame.mean(1).tolist()
