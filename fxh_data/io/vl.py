"""BIWI ``.vl`` frame codec.

Layout (docs/facts.md §1): little-endian uint32 vertex count N, then N×3 little-endian float32
(x, y, z per vertex), nothing else: the size is exactly 4 + 12·N bytes.
"""

from __future__ import annotations

import numpy as np

from fxh_data.errors import InputError

_HEADER = np.dtype("<u4")
_COORDS = np.dtype("<f4")


def decode_vl(data: bytes, source: str, expected_vertices: int | None = None) -> np.ndarray:
    """Parse one ``.vl`` frame: returns (N, 3) float32, raw units (BIWI millimetres, unsettled).

    The count is checked against the byte size before anything is allocated, so a lying
    header (e.g. 2^31 vertices) costs nothing.
    """
    if len(data) < 4:
        raise InputError(source, f"{len(data)} bytes, too short for a .vl header", "unreadable")
    n = int(np.frombuffer(data, _HEADER, count=1)[0])
    if len(data) != 4 + 12 * n:
        raise InputError(
            source, f"header says {n} vertices ({4 + 12 * n} bytes) but the file has {len(data)} bytes",
            "unreadable")
    if expected_vertices is not None and n != expected_vertices:
        raise InputError(source, f"{n} vertices, expected {expected_vertices}", "vertex_count")
    return np.frombuffer(data, _COORDS, count=3 * n, offset=4).reshape(n, 3)


def encode_vl(vertices: np.ndarray) -> bytes:
    """Serialise (N, 3) vertices as a ``.vl`` frame (float32, little-endian)."""
    v = np.ascontiguousarray(vertices, dtype=_COORDS)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"expected (N, 3) vertices, got {v.shape}")
    return np.array([v.shape[0]], _HEADER).tobytes() + v.tobytes()
