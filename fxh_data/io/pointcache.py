"""Point caches read: PC2 and MDD bytes → (T, V, 3) float32 frames (``read_point_cache``), for a
corpus whose frames come as one (``fxh_data.corpora.table``). Both formats are laid out in
``fxh_data.exports.animation``, which writes them. Nothing is allocated from a header: the
file's bytes, read whole, must be exactly what its header claims.
"""

from __future__ import annotations

import numpy as np

from fxh_data.errors import InputError

PC2_SIGNATURE = b"POINTCACHE2\0"
_PC2_HEADER = 32  # signature, version, points, start frame, sample rate, samples
POINT_CACHE_SUFFIXES = (".pc2", ".mdd")


def read_point_cache(data: bytes, source: str) -> np.ndarray:
    """PC2 or MDD bytes (by ``source``'s suffix) → (T, V, 3) float32; InputError (one line) for a
    file whose header does not match its size."""

    def bad(message: str) -> InputError:
        return InputError(source, message, "unreadable")

    if source.lower().endswith(".pc2"):
        if len(data) < _PC2_HEADER or data[:12] != PC2_SIGNATURE:
            raise bad("not a PC2 point cache (no POINTCACHE2 signature)")
        version, points = np.frombuffer(data, "<i4", 2, 12)
        samples = int(np.frombuffer(data, "<i4", 1, 28)[0])
        if version != 1:
            raise bad(f"PC2 version {version}, expected 1")
        start, order = _PC2_HEADER, "<f4"
        frames, points = samples, int(points)
    elif source.lower().endswith(".mdd"):
        if len(data) < 8:
            raise bad("not an MDD point cache (shorter than its header)")
        frames, points = (int(x) for x in np.frombuffer(data, ">i4", 2, 0))
        start, order = 8 + 4 * max(frames, 0), ">f4"
    else:
        raise bad(f"a point cache is {' or '.join(POINT_CACHE_SUFFIXES)}")
    if frames <= 0 or points <= 0:
        raise bad(f"header claims {frames} frames of {points} points")
    if len(data) != start + frames * points * 12:
        raise bad(f"header claims {frames} frames of {points} points ({start + frames * points * 12} bytes), "
                  f"the file has {len(data)} bytes")
    return np.frombuffer(data, order, frames * points * 3, start).reshape(frames, points, 3).astype(np.float32)
