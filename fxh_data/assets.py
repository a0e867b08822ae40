"""Files shipped inside the package (see assets/NOTICE for their origin and licence)."""

from __future__ import annotations

import os

import numpy as np

ROOT = os.path.join(os.path.dirname(__file__), "assets")
TOPOLOGY_PLY = os.path.join(ROOT, "biwi_topology.ply")
SPEECH_WAV = os.path.join(ROOT, "speech_44k1_mono.wav")


def biwi_topology() -> tuple[np.ndarray, np.ndarray]:
    """The real BIWI-topology face: vertices (23370, 3) float64 (unit-area normalised, CodeTalker
    orientation) and triangles (46068, 3) int64."""
    from fxh_data.io.mesh import read_ply

    with open(TOPOLOGY_PLY, "rb") as f:
        return read_ply(f.read(), TOPOLOGY_PLY)


def biwi_region(name: str) -> np.ndarray:
    """Vertex indices (0-based, int64) of a BIWI region: 'lve' (4996 lip vertices) or 'fdd'
    (7784 upper-face vertices)."""
    return read_region(os.path.join(ROOT, "biwi_regions", f"{name}.txt"))


def read_region(path: str) -> np.ndarray:
    """Vertex indices (0-based, int64) from a region list: integers separated by commas and/or
    white space, the format of the BIWI lists (and of ``export``'s ``regions/``)."""
    from fxh_data.errors import InputError
    from fxh_data.io.archive import open_regular

    with open_regular(path) as f:  # a fifo or device is refused, not opened
        tokens = f.read().decode("utf-8", errors="replace").replace(",", " ").split()
    if not tokens or not all(t.isdigit() for t in tokens):
        raise InputError(path, "expected 0-based vertex indices separated by commas or spaces", "unreadable")
    return np.array([int(t) for t in tokens], dtype=np.int64)
