"""glTF 2.0 binary (.glb) meshes: the one container both fxh glbs use (the VAT's companion mesh in
``vat.py`` and the morph-target animation here), per-vertex normals, and a sequence as morph
targets animated by their weights.

Normals are area-weighted (each triangle's unnormalised cross product, whose length is twice its
area, summed at its corners) and unit length; a vertex that bounds no area gets +Z (glTF's
front), as the format wants a unit vector there.

A morph-target animation (glTF 2.0 §3.7.2.2, §3.11): one mesh, the base positions and normals,
K targets holding POSITION and NORMAL deltas, their names in ``mesh.extras.targetNames`` (the
name list three.js, Blender and Unity's importers read), and one animation whose LINEAR sampler
takes the frame times ``t / fps`` seconds to the K weights of each frame, driving the node's
``weights``. The frame is ``base + Σ_k w_k · target_k``. Channel data (a rig's blend shapes and a
weights sequence) is one target per channel, exactly the rig's deltas and the sequence's weights.
Vertex data is a compact basis of the sequence: K singular vectors of the displacements from the
rest mesh (``basis``; weights in [0, 1], the base the rest mesh moved to each vector's lowest
weight), the fewest whose reconstruction stays within ``BASIS_TOLERANCE`` of the rest mesh's
bounding-box diagonal (0.1 mm on a 25 cm face), or K given; the reconstruction error of the
written (float32) values is reported.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass

import numpy as np

from fxh_data.errors import UsageError

GLB_MAGIC, GLB_VERSION, JSON_CHUNK, BIN_CHUNK = 0x46546C67, 2, 0x4E4F534A, 0x004E4942
FLOAT, UINT32 = 5126, 5125  # accessor componentType
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963  # bufferView target
TRIANGLES = 4
BASIS_TOLERANCE = 4e-4  # a vertex basis' largest error, as a fraction of the rest mesh's bounding-box diagonal
NO_AREA_NORMAL = (0.0, 0.0, 1.0)


def vertex_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float64 area-weighted unit normals of the (V, 3) ``positions`` on the (F, 3)
    counter-clockwise ``faces``; +Z where a vertex bounds no area."""
    p = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    cross = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
    summed = np.zeros_like(p)
    for corner in range(3):
        np.add.at(summed, f[:, corner], cross)
    length = np.linalg.norm(summed, axis=1, keepdims=True)
    return np.where(length > 0, summed / np.where(length > 0, length, 1), NO_AREA_NORMAL)


class GlbBuilder:
    """The binary chunk and the accessors of a glb being built: ``add`` appends an array as a
    buffer view and its accessor; ``bytes`` wraps a document around them."""

    def __init__(self) -> None:
        self.blobs: list[bytes] = []
        self.views: list[dict] = []
        self.accessors: list[dict] = []
        self.length = 0

    def add(self, array: np.ndarray, kind: str, target: int | None = ARRAY_BUFFER, bounds: bool = False) -> int:
        """The accessor index of ``array`` (float32, or uint32 for indices) as glTF type ``kind``
        (SCALAR, VEC2, VEC3); ``bounds``: with its min and max, as POSITION and times need."""
        data = np.ascontiguousarray(array, "<u4" if array.dtype.kind in "iu" else "<f4")
        blob = data.tobytes()
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": len(blob)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        self.blobs.append(blob + b"\0" * (-len(blob) % 4))
        self.length += len(self.blobs[-1])
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[kind]
        accessor = {"bufferView": len(self.views) - 1, "componentType": UINT32 if data.dtype.kind == "u" else FLOAT,
                    "count": data.size // width, "type": kind}
        if bounds:
            rows = data.reshape(-1, width)
            accessor["min"], accessor["max"] = rows.min(0).tolist(), rows.max(0).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def bytes(self, doc: dict) -> bytes:
        """The .glb of ``doc`` (its asset, buffers, bufferViews and accessors filled in)."""
        doc = {"asset": {"version": "2.0", "generator": "fxh"}, **doc, "buffers": [{"byteLength": self.length}],
               "bufferViews": self.views, "accessors": self.accessors}
        js = json.dumps(doc, separators=(",", ":")).encode()
        js += b" " * (-len(js) % 4)
        binary = b"".join(self.blobs)
        chunks = struct.pack("<II", len(js), JSON_CHUNK) + js + struct.pack("<II", len(binary), BIN_CHUNK) + binary
        return struct.pack("<III", GLB_MAGIC, GLB_VERSION, 12 + len(chunks)) + chunks


@dataclass(frozen=True)
class MorphAnimation:
    """A sequence as morph targets: ``base`` (V, 3) positions, ``targets`` (K, V, 3) deltas,
    ``weights`` (T, K), all float32, the frame ``base + weights[t] @ targets``; ``names`` (K,);
    ``max_error``/``rms_error``: the largest and the RMS distance over vertices and frames of
    that reconstruction from the sequence (0 for channel data, which it is by definition)."""

    base: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    names: tuple[str, ...]
    max_error: float
    rms_error: float

    def frames(self) -> np.ndarray:
        """(T, V, 3) float64: the frames the targets and weights make."""
        k, v, _ = self.targets.shape
        flat = self.weights.astype(np.float64) @ self.targets.reshape(k, -1).astype(np.float64)
        return self.base.astype(np.float64) + flat.reshape(len(self.weights), v, 3)


def basis(frames: np.ndarray, rest: np.ndarray, targets: int | None = None) -> MorphAnimation:
    """(T, V, 3) ``frames`` as K singular vectors of their displacements from the (V, 3) ``rest``
    mesh (uncentred: the sequence's mean pose is in the basis), each scaled and shifted so that
    its weights span [0, 1], the range importers' shape-key sliders take (Blender 3.4's clamps
    the animation to it): the base is the rest mesh plus each vector at its lowest weight.
    K = ``targets``, else the fewest (``_fewest``) whose largest vertex error is within
    ``BASIS_TOLERANCE`` of the rest mesh's bounding-box diagonal. Errors are measured on the
    float32 values written."""
    frames = np.asarray(frames, np.float64)
    rest = np.asarray(rest, np.float64)
    t, v, _ = frames.shape
    rank = min(t, 3 * v)
    if targets is not None and not 1 <= targets <= rank:
        raise UsageError(f"--targets {targets}: a sequence of {t} frames of {v} vertices has 1 to {rank} targets")
    d = (frames - rest).reshape(t, -1)
    u, s, vt = _singular(d)
    if targets is None:
        targets = _fewest(d, u, s, vt, BASIS_TOLERANCE * float(np.linalg.norm(np.ptp(rest, 0))), v)
    low, high = u[:, :targets].min(0), u[:, :targets].max(0)
    span = np.where(high > low, high - low, 1.0)
    weights = ((u[:, :targets] - low) / span).astype(np.float32)
    deltas = ((s[:targets] * span)[:, None] * vt[:targets]).reshape(targets, v, 3).astype(np.float32)
    base = rest + ((s[:targets] * low) @ vt[:targets]).reshape(v, 3)  # the pose at weights 0
    made = MorphAnimation(base.astype(np.float32), deltas, weights, tuple(f"basis_{k:03d}" for k in range(targets)),
                          0.0, 0.0)
    error = np.sqrt(((made.frames() - frames) ** 2).sum(-1))
    rms = float(np.sqrt((error ** 2).mean()))
    return MorphAnimation(made.base, deltas, weights, made.names, float(error.max()), rms)


def _singular(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The thin SVD (u (T, T), s (T,) descending, vt (T, 3V)) of the (T, 3V) ``d``, T ≪ 3V, through
    the eigenvectors of its (T, T) Gram matrix (LAPACK's SVD of the wide matrix runs 20 times
    longer); a direction of no variance (s at float64's rounding of the largest) is a zero row."""
    w, q = np.linalg.eigh(d @ d.T)
    order = np.argsort(w)[::-1]
    w, q = np.maximum(w[order], 0.0), q[:, order]
    s = np.sqrt(w)
    kept = s > s[0] * 1e-12 if len(s) and s[0] > 0 else np.zeros(len(s), bool)
    vt = np.zeros((len(s), d.shape[1]))
    vt[kept] = (q[:, kept].T @ d) / s[kept, None]
    return q, np.where(kept, s, 0.0), vt


def _fewest(d: np.ndarray, u: np.ndarray, s: np.ndarray, vt: np.ndarray, bound: float, v: int) -> int:
    """A K whose reconstruction of the (T, 3V) ``d`` from its first K singular vectors (``u, s,
    vt``) keeps every vertex within ``bound``. The largest error is at least the RMS one, which the
    singular values give, so the search starts where that is within the bound, then doubles the
    step and bisects: the fewest where the largest error falls with K (it need not, quite)."""
    t, rank = len(d), len(s)
    tail = np.sqrt(np.cumsum((s ** 2)[::-1])[::-1] / (t * v))  # the RMS error of K = 0 … rank − 1

    def within(k: int) -> bool:
        residual = d - (u[:, :k] * s[:k]) @ vt[:k]
        return bool(np.sqrt((residual.reshape(t, v, 3) ** 2).sum(-1)).max() <= bound)

    low = int(np.argmax(tail <= bound)) if (tail <= bound).any() else rank  # fewer fail by the RMS alone
    if low >= rank or within(max(low, 1)):
        return max(min(low, rank), 1)
    step, high = 1, low + 1
    while high < rank and not within(high):
        low, step = high, step * 2
        high = min(low + step, rank)
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (low, mid) if within(mid) else (mid, high)
    return high


def channels(neutral: np.ndarray, deltas: np.ndarray, weights: np.ndarray, names: tuple[str, ...]) -> MorphAnimation:
    """A rig's (V, 3) ``neutral`` and (C, V, 3) ``deltas`` driven by (T, C) ``weights`` in the
    rig's channel order, one target per channel, named ``names``."""
    return MorphAnimation(np.asarray(neutral, np.float32), np.asarray(deltas, np.float32),
                          np.asarray(weights, np.float32), tuple(names), 0.0, 0.0)


def morph_glb_bytes(anim: MorphAnimation, faces: np.ndarray, fps: float, name: str = "face") -> bytes:
    """The .glb of ``anim`` on the (F, 3) ``faces`` at ``fps``: base POSITION and NORMAL, each
    target's POSITION delta and NORMAL delta (the normals of base + target less the base's: the
    linear blend engines apply), the weights animation (LINEAR, frame t at t / fps s)."""
    g = GlbBuilder()
    base_normals = vertex_normals(anim.base, faces)
    attributes = {"POSITION": g.add(anim.base, "VEC3", bounds=True), "NORMAL": g.add(base_normals, "VEC3")}
    targets = []
    for delta in anim.targets:
        normal_delta = vertex_normals(anim.base.astype(np.float64) + delta, faces) - base_normals
        targets.append({"POSITION": g.add(delta, "VEC3", bounds=True), "NORMAL": g.add(normal_delta, "VEC3")})
    indices = g.add(np.asarray(faces).reshape(-1).astype(np.uint32), "SCALAR", ELEMENT_ARRAY_BUFFER)
    times = g.add(np.arange(len(anim.weights)) / float(fps), "SCALAR", None, bounds=True)
    weights = g.add(anim.weights.reshape(-1), "SCALAR", None)
    k = len(anim.targets)
    doc = {
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "weights": [0.0] * k, "extras": {"targetNames": list(anim.names)},
                    "primitives": [{"attributes": attributes, "indices": indices, "mode": TRIANGLES,
                                    "targets": targets}]}],
        "animations": [{"name": name, "samplers": [{"input": times, "output": weights, "interpolation": "LINEAR"}],
                        "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}],
    }
    return g.bytes(doc)
