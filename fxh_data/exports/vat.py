"""Vertex animation textures (VAT) for game engines and DCC tools, written with OpenEXR.

Mesh and texture are in glTF's space where the dataset's units and axes are known (the
manifest's ``space``, by default ``Corpus.space``): metres, +Y up, the face looking along +Z;
BIWI's millimetres in camera coordinates are rotated by π about x and scaled by 1/1000,
VOCASET's FLAME metres are already there, a declared centimetre mesh is scaled by 1/100 (a
unitless one is rotated, not scaled). Elsewhere both keep the raw units and axes. The texture
holds offsets from the companion mesh's rest positions, in the same units and axes, one pixel
per vertex (R, G, B = x, y, z) and one frame per block of rows: with width W = min(V, max_width)
a frame takes R = ceil(V / W) rows, vertex v of frame t sits at column v mod W, row t·R + v div W
(rows counted from the top, as the image is stored). Half or float, ZIP (lossless) compression;
the offset bounds, units, frame count, rows per frame and fps are header attributes and a JSON
sidecar.

The companion mesh is glTF 2.0 binary (.glb): the rest positions, the triangles, and in its
second UV channel (TEXCOORD_1) each vertex's lookup coordinate in frame 0,
``((v mod W + 0.5) / W, (v div W + 0.5) / H)``, in glTF's convention: the origin at the image's
top-left, V running down its rows. Frame t's row is then ``t·R / H`` further along V, and the sign
of that step is the importer's (``FRAME_V_SIGN``, in the sidecar as ``frame_v_sign``, with
``frame_v_step`` = R / H): glTF viewers and Unreal (whose UVs also start top-left; its glTF import
keeps V) add it; Blender and Unity, whose UVs start bottom-left, store 1 − v on import (Blender's
glTF importer, Unity's glTFast and UnityGLTF) and read the image's bottom row at v = 0, so there
frame t is ``v − t·R / H``. Sample with point filtering, no mipmaps, linear (not sRGB) colour.
"""

from __future__ import annotations

import math
import os

import numpy as np

from fxh_data.corpora import CorpusSpace
from fxh_data.exports.animation import axis_vector
from fxh_data.exports.gltf import ELEMENT_ARRAY_BUFFER, TRIANGLES, GlbBuilder, vertex_normals
from fxh_data.io.atomic import replacing, write_bytes, write_json

MAX_WIDTH = 8192
GLTF_AXES = "glTF's: +Y up, the face looking along +Z"
# importer → the sign of frame t's step t·R/H along V from its own TEXCOORD_1 (the module docstring);
# Blender's verified with Blender 3.4's glTF importer and EXR reader (tests/test_blender.py)
FRAME_V_SIGN = {"gltf": 1, "unreal": 1, "blender": -1, "unity": -1}


def to_gltf(space: CorpusSpace | None) -> np.ndarray:
    """(3, 3) matrix from a corpus' raw coordinates to glTF's space (metres, +Y up, front +Z);
    the identity when the corpus' space is not known; no scale for a unitless one."""
    if space is None:
        return np.eye(3)
    up, front = axis_vector(space.up), axis_vector(space.front)
    scale = 1.0 if space.metres is None else space.metres
    return np.stack([np.cross(up, front), up, front]) * scale  # rows: raw axes that become x, y, z


def layout(n_vertices: int, max_width: int = MAX_WIDTH) -> tuple[int, int]:
    """(width, rows per frame)."""
    width = min(n_vertices, max_width)
    return width, math.ceil(n_vertices / width)


def vat_image(offsets: np.ndarray, max_width: int = MAX_WIDTH) -> np.ndarray:
    """(T, V, 3) offsets → (T·R, W, 3) image in the layout above (unused pixels 0)."""
    t, v, _ = offsets.shape
    width, rows = layout(v, max_width)
    img = np.zeros((t, rows * width, 3), np.float32)
    img[:, :v] = offsets
    return img.reshape(t * rows, width, 3)


def lookup_uv(n_vertices: int, frames: int, max_width: int = MAX_WIDTH) -> np.ndarray:
    """(V, 2) frame-0 lookup coordinates at pixel centres."""
    width, rows = layout(n_vertices, max_width)
    v = np.arange(n_vertices)
    return np.column_stack([(v % width + 0.5) / width, (v // width + 0.5) / (frames * rows)]).astype(np.float32)


def glb_bytes(positions: np.ndarray, faces: np.ndarray, uv1: np.ndarray) -> bytes:
    """A minimal glTF 2.0 binary: one mesh, POSITION, NORMAL (area-weighted, ``gltf.vertex_normals``),
    TEXCOORD_0 (planar, for materials), TEXCOORD_1 (the VAT lookup), uint32 indices."""
    pos = np.asarray(positions, np.float32)
    span = np.ptp(pos[:, :2], 0)
    uv0 = (pos[:, :2] - pos[:, :2].min(0)) / np.where(span > 0, span, 1)
    g = GlbBuilder()
    attributes = {"POSITION": g.add(pos, "VEC3", bounds=True), "NORMAL": g.add(vertex_normals(pos, faces), "VEC3"),
                  "TEXCOORD_0": g.add(uv0, "VEC2"), "TEXCOORD_1": g.add(uv1, "VEC2")}
    indices = g.add(np.asarray(faces).reshape(-1).astype(np.uint32), "SCALAR", ELEMENT_ARRAY_BUFFER)
    return g.bytes({"scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": "vat_rest"}],
                    "meshes": [{"name": "vat_rest", "primitives": [{"attributes": attributes, "indices": indices,
                                                                    "mode": TRIANGLES}]}]})


def write_vat(path: str, frames: np.ndarray, rest: np.ndarray, faces: np.ndarray, fps: float, half: bool = True,
              max_width: int = MAX_WIDTH, space: CorpusSpace | None = None) -> dict:
    """Write ``path`` (.exr), ``<stem>.json`` and ``<stem>.glb`` from (T, V, 3) ``frames`` and the
    (V, 3) ``rest`` mesh in raw coordinates, in glTF's space when ``space`` (the corpus') is given;
    returns the sidecar."""
    import OpenEXR

    raw_to_out = to_gltf(space)
    rest = np.asarray(rest, np.float64)
    offsets = (np.asarray(frames, np.float64) - rest) @ raw_to_out.T
    units = "raw units" if space is None else "unitless" if space.metres is None else "m"
    img = vat_image(offsets.astype(np.float32), max_width)
    width, rows = layout(offsets.shape[1], max_width)
    meta = {"frames": int(offsets.shape[0]), "vertices": int(offsets.shape[1]), "fps": float(fps), "width": width,
            "height": int(img.shape[0]), "rows_per_frame": rows, "pixel_type": "half" if half else "float",
            "bounds_min": offsets.min((0, 1)).tolist(), "bounds_max": offsets.max((0, 1)).tolist(),
            "units": units, "axes": "the corpus' raw axes (not known)" if space is None else GLTF_AXES,
            "content": "offset from the rest mesh (glb), in its units and axes", "compression": "ZIP (lossless)",
            "frame_v_step": rows / int(img.shape[0]), "frame_v_sign": FRAME_V_SIGN}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
              "fxhFrames": meta["frames"], "fxhVertices": meta["vertices"], "fxhRowsPerFrame": rows,
              "fxhFps": float(fps), "fxhUnits": units, "fxhBoundsMin": np.array(meta["bounds_min"], np.float32),
              "fxhBoundsMax": np.array(meta["bounds_max"], np.float32)}
    with replacing(path, ".exr") as tmp, \
            OpenEXR.File(header, {"RGB": img.astype(np.float16 if half else np.float32)}) as f:  # it wants the suffix
        f.write(tmp)
    stem = os.path.splitext(path)[0]
    write_json(stem + ".json", meta)
    write_bytes(stem + ".glb", glb_bytes(rest @ raw_to_out.T, faces,
                                         lookup_uv(offsets.shape[1], offsets.shape[0], max_width)))
    return meta


def read_vat(path: str) -> tuple[np.ndarray, dict]:
    """(T, V, 3) offsets and the header attributes, read back with OpenEXR."""
    import OpenEXR

    with OpenEXR.File(path) as f:
        header = dict(f.header())
        img = np.asarray(f.channels()["RGB"].pixels, np.float32)
    t, v, rows = header["fxhFrames"], header["fxhVertices"], header["fxhRowsPerFrame"]
    return img.reshape(t, rows * img.shape[1], 3)[:, :v], header
