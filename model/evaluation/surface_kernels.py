"""The compiled kernels of ``fxh_model.evaluation.surface`` (numba: compiled on first use, cached on disk).

The hierarchy is stored in preorder: node n's left child is n + 1, its subtree ends before
``escape[n]`` (a leaf: n + 1), its right child is ``escape[n + 1]``; a leaf's triangles are
``first[n]`` … ``first[n] + count[n] - 1`` in leaf order. Per frame: ``geometry`` (F, GEOMETRY)
float64, each triangle's corner, edges, weights and inverse edge lengths in leaf order, and
``boxes`` (nodes, 6) float64, lo xyz then hi xyz.

Queries go in packets of ``PACKET`` neighbouring points that walk the hierarchy together: a box
is opened when it may hold a nearer triangle for any of them, and each triangle is measured for
all of them in one loop that the compiler turns into vector instructions. Loops run to an array's
length, not to the constant, so that they are vectorised rather than unrolled.
"""

import os
import sys

import numpy as np


def _prefer_512_bit_vectors() -> None:
    """Let LLVM vectorise with 512-bit registers where the CPU has them (AVX-512): by default it
    prefers 256-bit ones on Intel's server parts, and the packet loops below run ~1.6× faster with
    512 (``benchmarks/bench_eval.py``). A tuning choice within the same instruction set: the
    results are the same. It goes through numba's ``NUMBA_CPU_FEATURES`` (unless the user set
    it), which numba reads when it makes its code generator, on the process's first compilation:
    numba code compiled later in the process is tuned the same way, code compiled before keeps
    256-bit. Numba's cache is keyed by the features, so the two builds never mix."""
    if "NUMBA_CPU_FEATURES" in os.environ:
        return
    import llvmlite.binding as llvm

    features = llvm.get_host_cpu_features().flatten()
    if "+avx512f" in features.split(","):
        os.environ["NUMBA_CPU_FEATURES"] = features + ",-prefer-256-bit"
        if "numba" in sys.modules:  # imported before us: its configuration read the environment then
            sys.modules["numba"].core.config.reload_config()


_prefer_512_bit_vectors()
import numba  # noqa: E402

LEAF_TRIANGLES = 4  # triangles a leaf holds (measured: 2–8 are within 5 % on the BIWI face)
PACKET = 16  # points walked together (measured: 8 is not vectorised, 32 opens too many boxes)
MAX_DEPTH = 64  # a median split halves every level: 2^64 triangles are beyond any mesh
# a triangle's row of per-frame geometry: corner a, edges e0 = b − a, e1 = c − a, e2 = c − b, the
# three factors of the barycentric weights, 1 / |e0|², 1 / |e1|², 1 / |e2|²
GEOMETRY = 18
CONTRACT = {"contract"}  # fused multiply-adds: one rounding where two were; NaN and inf kept


@numba.njit(cache=True)
def build(centroids, leaf_size):
    """A kd-split of the (F, 3) ``centroids`` on the longest axis of their extent, at the median
    rounded to whole leaves of ``leaf_size``, in preorder. Returns the order (leaf order → input
    index), escape, first, count."""
    n = len(centroids)
    order = np.arange(n)
    capacity = 2 * n
    parent = np.full(capacity, -1, np.int64)
    first = np.zeros(capacity, np.int64)
    count = np.zeros(capacity, np.int64)
    # pending subtrees (parent, first triangle, triangles), the left one on top so that it is
    # numbered next
    pending = np.empty((2 * MAX_DEPTH, 3), np.int64)
    pending[0, 0], pending[0, 1], pending[0, 2] = -1, 0, n
    top, nodes = 1, 0
    while top > 0:
        top -= 1
        node, s, c = nodes, pending[top, 1], pending[top, 2]
        parent[node] = pending[top, 0]
        nodes += 1
        if c <= leaf_size:
            first[node], count[node] = s, c
            continue
        part = order[s:s + c]
        extent = np.empty(3)
        for k in range(3):
            values = centroids[part, k]
            extent[k] = values.max() - values.min()
        order[s:s + c] = part[np.argsort(centroids[part, np.argmax(extent)], kind="mergesort")]
        half = (c + 2 * leaf_size - 1) // (2 * leaf_size) * leaf_size  # the first half of the leaves
        pending[top, 0], pending[top, 1], pending[top, 2] = node, s + half, c - half
        pending[top + 1, 0], pending[top + 1, 1], pending[top + 1, 2] = node, s, half
        top += 2
    size = np.ones(nodes, np.int64)
    for node in range(nodes - 1, 0, -1):  # descendants come after their ancestors
        size[parent[node]] += size[node]
    escape = np.arange(nodes) + size
    return order, escape, first[:nodes].copy(), count[:nodes].copy()


@numba.njit(parallel=True, cache=True)
def refit(vertices, triangles, escape, first, count):
    """This frame's (F, GEOMETRY) triangle geometry (``triangles`` in leaf order) and
    (nodes, 6) boxes."""
    geometry = np.empty((len(triangles), GEOMETRY))
    for t in numba.prange(len(triangles)):
        i, j, k = triangles[t, 0], triangles[t, 1], triangles[t, 2]
        a0, a1, a2 = vertices[i, 0], vertices[i, 1], vertices[i, 2]
        e0x, e0y, e0z = vertices[j, 0] - a0, vertices[j, 1] - a1, vertices[j, 2] - a2
        e1x, e1y, e1z = vertices[k, 0] - a0, vertices[k, 1] - a1, vertices[k, 2] - a2
        nx, ny, nz = e0y * e1z - e0z * e1y, e0z * e1x - e0x * e1z, e0x * e1y - e0y * e1x
        a00 = e0x * e0x + e0y * e0y + e0z * e0z
        a01 = e0x * e1x + e0y * e1y + e0z * e1z
        a11 = e1x * e1x + e1y * e1y + e1z * e1z
        e2x, e2y, e2z = e1x - e0x, e1y - e0y, e1z - e0z
        a22 = e2x * e2x + e2y * e2y + e2z * e2z
        area2 = nx * nx + ny * ny + nz * nz  # (2 × area)², also a00 a11 − a01²
        g = geometry[t]
        g[0], g[1], g[2] = a0, a1, a2
        g[3], g[4], g[5] = e0x, e0y, e0z
        g[6], g[7], g[8] = e1x, e1y, e1z
        g[9], g[10], g[11] = e2x, e2y, e2z
        if area2 > 0.0:
            inverse = 1.0 / area2
            g[12], g[13], g[14] = a11 * inverse, a01 * inverse, a00 * inverse
        else:  # no plane: NaN weights are never inside, so the edges decide
            g[12], g[13], g[14] = np.nan, np.nan, np.nan
        g[15] = 1.0 / a00 if a00 > 0.0 else 0.0  # a zero-length edge is its first point
        g[16] = 1.0 / a11 if a11 > 0.0 else 0.0
        g[17] = 1.0 / a22 if a22 > 0.0 else 0.0
    boxes = np.empty((len(escape), 6))
    # the leaves, from their triangles' corners as measured (a, a + e0, a + e1)
    for node in numba.prange(len(escape)):
        if escape[node] != node + 1:
            continue
        for k in range(3):
            lo, hi = np.inf, -np.inf
            for t in range(first[node], first[node] + count[node]):
                corner_a = geometry[t, k]
                corner_b = corner_a + geometry[t, 3 + k]
                corner_c = corner_a + geometry[t, 6 + k]
                lo = min(lo, corner_a, corner_b, corner_c)
                hi = max(hi, corner_a, corner_b, corner_c)
            boxes[node, k], boxes[node, 3 + k] = lo, hi
    for node in range(len(escape) - 1, -1, -1):  # then the inner nodes, children before parents
        if escape[node] != node + 1:
            a, b = node + 1, escape[node + 1]
            for k in range(3):
                boxes[node, k] = min(boxes[a, k], boxes[b, k])
                boxes[node, 3 + k] = max(boxes[a, 3 + k], boxes[b, 3 + k])
    return geometry, boxes


@numba.njit(inline="always")
def box_distance2(boxes, node, px, py, pz):
    """Squared distance from p to the node's box (0 inside)."""
    dx = max(boxes[node, 0] - px, 0.0, px - boxes[node, 3])
    dy = max(boxes[node, 1] - py, 0.0, py - boxes[node, 4])
    dz = max(boxes[node, 2] - pz, 0.0, pz - boxes[node, 5])
    return dx * dx + dy * dy + dz * dz


@numba.njit(inline="always")
def box_is_needed(boxes, node, x, y, z, best):
    """Whether the node's box is nearer than ``best`` to any point of the packet."""
    needed = False
    for j in range(x.shape[0]):
        needed |= box_distance2(boxes, node, x[j], y[j], z[j]) < best[j]
    return needed


@numba.njit(inline="always")
def clamp01(x):
    return min(max(x, 0.0), 1.0)


@numba.njit(inline="always")
def lower_to_triangle(geometry, t, x, y, z, best):
    """Lower each packet point's ``best`` to its squared distance to triangle ``t``: to its
    projection where that is inside the triangle, else to the nearest of its three edges (a
    triangle of zero area: to its edges). Branch-free, so that it is vectorised. The projection
    is measured as the point a + u e0 + v e1 of the triangle, not as the height over the plane:
    on a sliver, whose plane and weights rounding makes meaningless, it is still a point of the
    triangle, so the result never undercuts the true distance, and the edges (which a sliver
    lies within rounding of) are measured too."""
    ax, ay, az = geometry[t, 0], geometry[t, 1], geometry[t, 2]
    e0x, e0y, e0z = geometry[t, 3], geometry[t, 4], geometry[t, 5]
    e1x, e1y, e1z = geometry[t, 6], geometry[t, 7], geometry[t, 8]
    e2x, e2y, e2z = geometry[t, 9], geometry[t, 10], geometry[t, 11]
    w00, w01, w11 = geometry[t, 12], geometry[t, 13], geometry[t, 14]
    i0, i1, i2 = geometry[t, 15], geometry[t, 16], geometry[t, 17]
    for j in range(x.shape[0]):
        apx, apy, apz = x[j] - ax, y[j] - ay, z[j] - az
        d0 = apx * e0x + apy * e0y + apz * e0z
        d1 = apx * e1x + apy * e1y + apz * e1z
        u = w00 * d0 - w01 * d1  # barycentric weights of b and c at the projection
        v = w11 * d1 - w01 * d0
        t0, t1 = clamp01(d0 * i0), clamp01(d1 * i1)
        x0, y0, z0 = apx - t0 * e0x, apy - t0 * e0y, apz - t0 * e0z
        x1, y1, z1 = apx - t1 * e1x, apy - t1 * e1y, apz - t1 * e1z
        bpx, bpy, bpz = apx - e0x, apy - e0y, apz - e0z
        t2 = clamp01((bpx * e2x + bpy * e2y + bpz * e2z) * i2)
        x2, y2, z2 = bpx - t2 * e2x, bpy - t2 * e2y, bpz - t2 * e2z
        edges = min(x0 * x0 + y0 * y0 + z0 * z0, x1 * x1 + y1 * y1 + z1 * z1, x2 * x2 + y2 * y2 + z2 * z2)
        qx, qy, qz = apx - u * e0x - v * e1x, apy - u * e0y - v * e1y, apz - u * e0z - v * e1z
        inside = (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0)
        best[j] = min(best[j], min(qx * qx + qy * qy + qz * qz, edges) if inside else edges)


@numba.njit(parallel=True, cache=True)
def descend(points, geometry, escape, first, count, boxes):
    """For each of the (N, 3) points: the leaf reached by stepping into the nearer child box
    from the root, and the squared distance to its nearest triangle (an upper bound of the
    point's)."""
    leaf = np.empty(len(points), np.int64)
    bound = np.full(len(points), np.inf)
    for i in numba.prange(len(points)):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        node = 0
        while escape[node] != node + 1:
            a, b = node + 1, escape[node + 1]
            node = b if box_distance2(boxes, b, px, py, pz) < box_distance2(boxes, a, px, py, pz) else a
        leaf[i] = node
        lower_to_triangle_range(geometry, first[node], first[node] + count[node], points[i:i + 1, 0],
                                points[i:i + 1, 1], points[i:i + 1, 2], bound[i:i + 1])
    return leaf, bound


@numba.njit(inline="always")
def lower_to_triangle_range(geometry, begin, end, x, y, z, best):
    for t in range(begin, end):
        lower_to_triangle(geometry, t, x, y, z, best)


@numba.njit(parallel=True, cache=True, fastmath=CONTRACT)
def query(points, walk, bound, vertices, geometry, escape, first, count, boxes, tasks, out):
    """The distances of the (N, 3) ``points`` into ``out`` (N,). Each point's squared distance
    is bounded from above by ``bound`` (N,), or, when ``vertices`` (V, 3) has rows, by its
    distance to vertex i mod V (the points: meshes of V vertices stacked). Packets of points
    consecutive in ``walk`` go through the hierarchy together, the nearer child first (as seen
    from the packet's centre); a box is skipped only when it is no nearer than the best found for
    every point of the packet, so the search is exhaustive."""
    n, v = len(walk), len(vertices)
    packets = (n + PACKET - 1) // PACKET
    tasks = min(packets, tasks)
    for task in numba.prange(tasks):
        x, y, z, best = np.empty(PACKET), np.empty(PACKET), np.empty(PACKET), np.empty(PACKET)
        pending = np.empty(2 * MAX_DEPTH, np.int64)
        for packet in range(task * packets // tasks, (task + 1) * packets // tasks):
            start = packet * PACKET
            for j in range(PACKET):  # a short last packet repeats its last point
                i = walk[min(start + j, n - 1)]
                x[j], y[j], z[j] = points[i, 0], points[i, 1], points[i, 2]
                if v:
                    k = i % v
                    dx, dy, dz = x[j] - vertices[k, 0], y[j] - vertices[k, 1], z[j] - vertices[k, 2]
                    best[j] = dx * dx + dy * dy + dz * dz
                else:
                    best[j] = bound[i]
            cx, cy, cz = x.mean(), y.mean(), z.mean()
            pending[0], top = 0, 1
            while top > 0:
                top -= 1
                node = pending[top]
                if not box_is_needed(boxes, node, x, y, z, best):
                    continue
                if escape[node] == node + 1:
                    lower_to_triangle_range(geometry, first[node], first[node] + count[node], x, y, z, best)
                    continue
                near, far = node + 1, escape[node + 1]
                if box_distance2(boxes, near, cx, cy, cz) > box_distance2(boxes, far, cx, cy, cz):
                    near, far = far, near
                pending[top], pending[top + 1] = far, near  # the nearer on top: walked first
                top += 2
            for j in range(min(PACKET, n - start)):
                out[walk[start + j]] = np.sqrt(best[j])
