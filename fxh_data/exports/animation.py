"""Animation files: mesh-frame sequences (.obj / .ply) and point caches that DCC tools read
natively (Blender's Mesh Cache modifier, 3ds Max, Houdini, LightWave): PC2 and MDD, plus the
rest mesh as OBJ, so a user loads both and presses play.

- PC2 (Point Cache 2): little-endian. ``char[12] "POINTCACHE2\\0"``, ``int32 version = 1``,
  ``int32 points``, ``float32 start frame``, ``float32 sample rate`` (frames per sample, 1.0),
  ``int32 samples``, then samples × points × (x, y, z) float32.
- MDD (LightWave Motion Designer): big-endian. ``int32 frames``, ``int32 points``,
  ``float32 time[frames]`` in seconds, then frames × points × (x, y, z) float32.

Coordinates are written as they are (the corpus' raw units and axes); both formats depend on the
vertex order, which fxh never changes. Where a corpus' axes are known (``Corpus.space``),
``blender_import`` gives the OBJ import axes that stand its face upright in Blender (Z up, the
face looking along −Y, as Blender's front view sees it). Blender's OBJ importers put that axis
conversion in the object's rotation and leave the vertex coordinates as in the file, so the
Mesh Cache modifier keeps its default axes. Blender's timeline starts at frame 1 while the
modifier plays cache frame ``scene frame − Frame Start`` (its default Time Mode "Frame" ignores the
PC2 header's start frame), hence Frame Start 1.
"""

from __future__ import annotations

import io
import os

import numpy as np

from fxh_data.corpora import CorpusSpace, corpora
from fxh_data.dataset.records import ABSENT, Manifest
from fxh_data.errors import UsageError
from fxh_data.io.atomic import write_bytes
from fxh_data.io.outdir import OutputFolder
from fxh_data.io.pointcache import PC2_SIGNATURE

BLENDER_FRAME_START = 1  # Blender's first scene frame: the Mesh Cache modifier's Frame Start


def corpus_space(corpus: str) -> CorpusSpace | None:
    """The raw units and axes of a registered corpus; None where they are not known."""
    known = corpora().get(corpus)
    return None if known is None else known.space


def dataset_space(manifest: Manifest, subject: str | None = None) -> CorpusSpace | None:
    """The raw units and axes a prepared dataset records: ``subject``'s, or (None) the dataset's
    where its subjects share one; None where not declared. A dataset made before the manifest
    recorded them: its corpus' ``space``."""
    if manifest.space is ABSENT:
        return corpus_space(manifest.corpus)
    entry = manifest.subjects.get(subject) if subject is not None else None
    record = manifest.space if subject is None else None if entry is None or entry.space is ABSENT else entry.space
    return None if record is None else CorpusSpace.from_json(record)


def dataset_units(manifest: Manifest) -> str:
    """The unit of a dataset's raw coordinates as messages name it: ``"cm"``, ``"mm"``, ``"m"``,
    ``"unitless"``, ``"raw units"`` where not declared, or each subject's where they differ
    (``"raw units per subject: F1 cm, M1 mm"``)."""
    if manifest.space is ABSENT:
        space = corpus_space(manifest.corpus)
        return "raw units" if space is None else space.unit
    units = {s: "raw units" if not isinstance(v.space, dict) else v.space.get("units", "raw units")
             for s, v in manifest.subjects.items()}
    if len(set(units.values())) <= 1:
        return next(iter(units.values()), "raw units")
    return "raw units per subject: " + ", ".join(f"{s} {u}" for s, u in units.items())


def axis_vector(axis: str) -> np.ndarray:
    """``"-Y"`` → (0, −1, 0)."""
    v = np.zeros(3)
    v["XYZ".index(axis[-1])] = -1.0 if axis.startswith("-") else 1.0
    return v


def _negated(axis: str) -> str:
    return axis[1:] if axis.startswith("-") else f"-{axis}"


def blender_import(space: CorpusSpace | None) -> dict:
    """The OBJ import axes (Blender's labels: ``"Z"``, ``"-Y"``) that stand the face upright in
    Blender, and the Mesh Cache modifier's Frame Start. Blender's Forward Axis is the file axis
    that becomes its +Y; a face looks along −Y. Unknown axes: no conversion (Forward Y, Up Z)."""
    if space is None:
        return {"forward": "Y", "up": "Z", "frame_start": BLENDER_FRAME_START}
    return {"forward": _negated(space.front), "up": space.up, "frame_start": BLENDER_FRAME_START}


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
        raise UsageError(f"{path}: a point cache is .pc2 or .mdd")


def write_mesh_frames(frames: np.ndarray, faces: np.ndarray, folder: str, fmt: str) -> list[str]:
    """One ``frame_NNNNN.obj`` or ``.ply`` per frame of (T, V, 3) into ``folder``, vertex order kept.
    ``folder`` must be new, empty or an earlier frames folder of fxh's (``.fxh-frames``)."""
    if fmt not in ("obj", "ply"):
        raise UsageError(f"mesh frames are obj or ply, not {fmt!r}")
    with OutputFolder(folder, "frames") as claimed:
        paths = _write_frames(frames, faces, folder, fmt)
        claimed.write_marker({"frames": len(paths), "format": fmt})
    return paths


def _write_frames(frames: np.ndarray, faces: np.ndarray, folder: str, fmt: str) -> list[str]:
    import trimesh

    from fxh_data.io.mesh import write_obj

    paths = []
    for i, frame in enumerate(frames):
        path = os.path.join(folder, f"frame_{i + 1:05d}.{fmt}")
        if fmt == "obj":
            buf = io.BytesIO()
            write_obj(buf, np.asarray(frame, np.float64), faces)
            write_bytes(path, buf.getvalue(), durable=False)
        else:
            mesh = trimesh.Trimesh(np.asarray(frame, np.float64), faces, process=False)
            write_bytes(path, mesh.export(file_type="ply"), durable=False)
        paths.append(path)
    return paths
