"""Point caches that DCC tools read natively (Blender's Mesh Cache modifier, 3ds Max, Houdini,
LightWave): PC2 and MDD, plus the rest mesh as OBJ, so a user loads both and presses play.

- PC2 (Point Cache 2): little-endian. ``char[12] "POINTCACHE2\\0"``, ``int32 version = 1``,
  ``int32 points``, ``float32 start frame``, ``float32 sample rate`` (frames per sample, 1.0),
  ``int32 samples``, then samples × points × (x, y, z) float32.
- MDD (LightWave Motion Designer): big-endian. ``int32 frames``, ``int32 points``,
  ``float32 time[frames]`` in seconds, then frames × points × (x, y, z) float32.

Coordinates are written as they are (the corpus' raw units and axes); both formats depend on the
vertex order, which fxh never changes. In Blender, import the OBJ with "Forward: Y, Up: Z" (no
axis conversion, so it matches the cache) and keep the Mesh Cache modifier's default axes.
"""

from __future__ import annotations

import numpy as np

from .io.atomic import write_bytes

PC2_SIGNATURE = b"POINTCACHE2\0"


def pc2_bytes(frames: np.ndarray, start_frame: float = 0.0) -> bytes:
    """(T, V, 3) → PC2 file bytes."""
    f = np.ascontiguousarray(frames, dtype="<f4")
    t, v, _ = f.shape
    header = (PC2_SIGNATURE + np.array([1, v], "<i4").tobytes() + np.array([start_frame, 1.0], "<f4").tobytes()
              + np.array([t], "<i4").tobytes())
    return header + f.tobytes()


def mdd_bytes(frames: np.ndarray, fps: float) -> bytes:
    """(T, V, 3) → MDD file bytes (frame times t / fps seconds)."""
    f = np.ascontiguousarray(frames, dtype=">f4")
    t, v, _ = f.shape
    return np.array([t, v], ">i4").tobytes() + (np.arange(t) / fps).astype(">f4").tobytes() + f.tobytes()


def write_cache(path: str, frames: np.ndarray, fps: float) -> None:
    """Write ``path`` as PC2 or MDD by its suffix, atomically."""
    if path.lower().endswith(".pc2"):
        write_bytes(path, pc2_bytes(frames))
    elif path.lower().endswith(".mdd"):
        write_bytes(path, mdd_bytes(frames, fps))
    else:
        raise ValueError(f"{path}: a point cache is .pc2 or .mdd")
