"""Exact unsigned point-to-surface distances for animated meshes of one fixed topology.

A face sequence keeps its triangles and moves its vertices by millimetres, so the bounding-volume
hierarchy over its triangles is built once per topology (from any one frame) and only refitted
to each frame, O(F). Queries walk it in packets of neighbouring points, each point's search
bounded from the start by its distance to its own vertex when the points are meshes of the same
topology (predictions). Everything is float64 and exact up to rounding (the squares overflow
beyond ~1e154, far outside any face's units): a box is skipped only
when it is provably no nearer than the answer, whatever shape the hierarchy has after refitting
(a poor fit costs time, never accuracy).

Why not a library: open3d's raycasting scene (Embree) builds its hierarchy anew for every frame
(about as costly as its query), works in float32 and does not expose Embree's refit; MeshLab's
filter (pymeshlab, the authors' tool) is slower still and returns float32 from an approximate
search. ``benchmarks/bench_eval.py`` measures the three on the BIWI face.

Arrays: vertices (V, 3), triangles (F, 3) vertex indices, points (N, 3), all in one unit.
"""

from __future__ import annotations

import numpy as np

from fxh_data.errors import DependencyError


def _kernels():
    """The compiled kernels, imported on first use: numba comes with the ``eval`` extra."""
    try:
        from fxh_model.evaluation import surface_kernels
    except ImportError as exc:
        raise DependencyError(f"the surface metric needs numba, which cannot be imported ({exc}): pip install "
                              "'fxh[eval]', or skip the metric with --no-surface") from None
    return surface_kernels


class SurfaceDistance:
    """The surface of one topology, ``faces`` (F, 3) vertex indices, its hierarchy grouped by
    ``vertices`` (V, 3), any one frame of it (any frame gives the same distances; a typical one
    the fastest)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        kernels = _kernels()
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (V, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"triangles must be (F, 3) vertex indices with F > 0, got {faces.shape} {faces.dtype}")
        if faces.min() < 0 or faces.max() >= len(vertices):
            bad = int(faces.min()) if faces.min() < 0 else int(faces.max())
            raise ValueError(f"a triangle names vertex {bad}; the vertices are 0 … {len(vertices) - 1}")
        self.n_vertices = len(vertices)
        self.faces = np.ascontiguousarray(faces, np.int64)
        order, self._escape, self._first, self._count = kernels.build(vertices[self.faces].mean(1),
                                                                         kernels.LEAF_TRIANGLES)
        self._triangles = np.ascontiguousarray(self.faces[order])  # in leaf order
        # the vertices in a kd-order whose cells are packets: a packet is a patch of the surface
        self._walk = kernels.build(vertices, kernels.PACKET)[0]
        on_surface = np.zeros(self.n_vertices, bool)
        on_surface[self.faces.ravel()] = True
        self._loose = np.flatnonzero(~on_surface)  # vertices of no triangle
        self._walks: dict[int, np.ndarray] = {}  # the walk for k stacked meshes, made on first use

    def distances(self, frame: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N,) float64 distance of each of the (N, 3) ``points`` to the surface of ``frame``
        ((V, 3), this topology's vertices). When N is a multiple of V the points are taken to be
        meshes of this topology, stacked, and each point's search is bounded from the start by
        the distance to its own vertex where that is a triangle's (for speed only: the distances
        are the same up to rounding). A point with a non-finite coordinate gets NaN."""
        kernels = _kernels()
        frame = np.ascontiguousarray(frame, np.float64)
        points = np.ascontiguousarray(points, np.float64)
        if frame.shape != (self.n_vertices, 3):
            raise ValueError(f"a frame of this topology is ({self.n_vertices}, 3), got {frame.shape}")
        if not np.isfinite(frame).all():
            raise ValueError("the frame has vertices that are not finite: it has no surface to measure to")
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        geometry, boxes = kernels.refit(frame, self._triangles, self._escape, self._first, self._count)
        tree = geometry, self._escape, self._first, self._count, boxes
        meshes, extra = divmod(len(points), self.n_vertices)
        if extra == 0 and meshes:  # bounded by the distance to their own vertices
            if meshes not in self._walks:
                # vertex by vertex, each in every mesh: the meshes' copies of a vertex lie close
                # together, so a packet covers a smaller patch
                self._walks[meshes] = (self._walk[:, None] + self.n_vertices * np.arange(meshes)).ravel()
            walk, bound, own = self._walks[meshes], np.empty(0), frame
            if len(self._loose):  # a loose vertex bounds nothing: inf where it is
                own = frame.copy()
                own[self._loose] = np.inf
        else:  # any points: each where a descent into the nearer box leads, packed by that leaf
            leaf, bound = kernels.descend(points, *tree)
            walk, own = np.argsort(leaf, kind="stable"), np.empty((0, 3))
        out = np.empty(len(points))
        kernels.query(points, walk, bound, own, *tree, 4 * kernels.numba.get_num_threads(), out)
        out[~np.isfinite(points).all(1)] = np.nan
        return out
