"""Order-exact mesh IO: ``.obj`` and legacy ``.vtk`` polydata (read directly), ``.ply`` (trimesh).

Every reader returns the vertices exactly as stored, in file order, with nothing merged or
dropped: (V, 3) float64 in the file's units, and the triangles (F, 3) int64 (polygons fan-
triangulated) or None for point-only files.

OBJ is parsed here rather than with trimesh because trimesh drops unreferenced vertices and may
reorder them when ``vt``/``vn`` are present (docs/facts.md §1), which would break the BIWI topology.
"""

from __future__ import annotations

import io
import itertools
import re

import numpy as np

from ..errors import InputError
from .atomic import write_bytes

MESH_SUFFIXES = (".obj", ".ply", ".vtk")


_OBJ_V = re.compile(rb"^v[ \t]+([^\r\n]*)", re.M)
_OBJ_F = re.compile(rb"^f[ \t]+([^\r\n]*)", re.M)


def _obj_faces(f_lines: list[bytes], source: str) -> np.ndarray:
    """1-based (or negative) vertex indices of the triangulated faces, (F, 3) int64."""
    try:
        joined = b" ".join(f_lines)
        n_tokens = len(joined.split())
        k = f_lines[0].split()[0].count(b"/") + 1
        if n_tokens == 3 * len(f_lines) and joined.count(b"/") == (k - 1) * n_tokens:
            # All triangles in one style (v, v/vt, v//vn, v/vt/vn): one vectorised parse.
            flat = np.array(joined.replace(b"//", b"/0/").replace(b"/", b" ").split(), dtype=np.int64)
            return flat.reshape(-1, 3, k)[:, :, 0]
        polys = [[int(t.split(b"/", 1)[0]) for t in ln.split()] for ln in f_lines]
        tris = [(p[0], p[k], p[k + 1]) for p in polys for k in range(1, len(p) - 1)]
        return np.array(tris, dtype=np.int64).reshape(-1, 3)
    except (ValueError, IndexError, OverflowError):  # OverflowError: an index past int64
        raise InputError(source, "malformed 'f' line", "unreadable") from None


def _in_range(faces: np.ndarray, n_vertices: int, source: str) -> np.ndarray:
    """``faces`` (F, 3) int64, once every index is known to name one of the ``n_vertices``."""
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise InputError(source, "a face refers to a vertex that does not exist", "unreadable")
    return faces


def read_obj(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Every ``v`` line in file order (referenced or not) and the ``f`` lines' vertex indices
    (``v``, ``v/vt``, ``v//vn``, ``v/vt/vn``; negative indices count from the end)."""
    v_lines = _OBJ_V.findall(data)
    if not v_lines:
        raise InputError(source, "no 'v' lines: not an OBJ mesh", "unreadable")
    try:
        tokens = b" ".join(v_lines).split()
        if len(tokens) == 3 * len(v_lines):
            verts = np.array(tokens, dtype=np.float64).reshape(-1, 3)
        else:  # 'v x y z [w | r g b]': the first three numbers are the position
            verts = np.array([ln.split()[:3] for ln in v_lines], dtype=np.float64)
    except ValueError:
        raise InputError(source, "malformed 'v' line", "unreadable") from None
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise InputError(source, "a 'v' line has fewer than 3 coordinates", "unreadable")
    f_lines = _OBJ_F.findall(data)
    if not f_lines:
        return verts, None
    n = len(verts)
    faces = _obj_faces(f_lines, source)
    return verts, _in_range(np.where(faces > 0, faces - 1, faces + n), n, source)


_PLY_ELEMENT = re.compile(rb"^element[ \t]+(\S+)[ \t]+([0-9]{1,20})[ \t]*\r?$", re.M)


def _ply_vertex_count(data: bytes, source: str) -> int:
    """The vertex count a PLY header declares, once its element counts are known to fit the
    file: every row takes at least one byte, so a count past the file's size is a lie that
    trimesh would allocate for."""
    end = data.find(b"end_header")
    if end < 0:
        raise InputError(source, "unreadable PLY: no end_header", "unreadable")
    counts = {name: int(n) for name, n in _PLY_ELEMENT.findall(data[:end])}
    if sum(counts.values()) > len(data) - end:
        raise InputError(source, f"PLY header declares {sum(counts.values())} rows, more than its {len(data)} bytes "
                         "can hold", "unreadable")
    return counts.get(b"vertex", 0)


def read_ply(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    import trimesh

    data = bytes(data)  # bytes methods for the header; a mesh is small
    declared = _ply_vertex_count(data, source)
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type="ply", process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises many types on malformed files
        raise InputError(source, f"unreadable PLY: {exc}", "unreadable") from None
    if getattr(loaded, "vertices", None) is None:  # e.g. an empty Scene for a header without elements
        raise InputError(source, f"unreadable PLY: no vertices (trimesh made a {type(loaded).__name__})", "unreadable")
    verts = np.asarray(loaded.vertices, dtype=np.float64)
    if len(verts) != declared:  # trimesh reads a truncated ASCII body without a word
        raise InputError(source, f"PLY header declares {declared} vertices, the file holds {len(verts)}", "unreadable")
    faces = getattr(loaded, "faces", None)
    if faces is None or len(faces) == 0:
        return verts, None
    return verts, _in_range(np.asarray(faces, dtype=np.int64), len(verts), source)


_VTK_TYPES = {"float": ">f4", "double": ">f8", "int": ">i4", "unsigned_int": ">u4", "short": ">i2",
              "unsigned_short": ">u2", "long": ">i8", "unsigned_long": ">u8", "vtktypeint64": ">i8",
              "vtktypeint32": ">i4", "char": ">i1", "unsigned_char": ">u1"}


class _VTKCursor:
    """Walks a legacy VTK file: text lines, then ASCII or big-endian binary blocks."""

    def __init__(self, data: bytes, binary: bool, pos: int, source: str) -> None:
        self.data, self.binary, self.pos, self.source = data, binary, pos, source

    def line(self) -> str | None:
        while self.pos < len(self.data):
            end = self.data.find(b"\n", self.pos)
            end = len(self.data) if end < 0 else end
            text = self.data[self.pos:end].decode("latin-1").strip()
            self.pos = end + 1
            if text:
                return text
        return None

    def values(self, count: int, type_name: str) -> np.ndarray:
        """The next ``count`` values: a binary block checked against the bytes left, or ASCII
        tokens read line by line as they come (never allocated from ``count``)."""
        if count < 0:
            raise InputError(self.source, f"VTK count {count} is negative", "unreadable")
        dtype = np.dtype(_VTK_TYPES.get(type_name.lower(), ">f4"))
        if self.binary:
            nbytes = count * dtype.itemsize
            if self.pos + nbytes > len(self.data):
                raise InputError(self.source, "VTK binary block is truncated", "unreadable")
            out = np.frombuffer(self.data, dtype, count, self.pos)
            self.pos += nbytes
            return out
        tokens: list[bytes] = []
        while len(tokens) < count:
            end = self.data.find(b"\n", self.pos)
            end = len(self.data) if end < 0 else end
            if self.pos >= len(self.data):
                raise InputError(self.source, f"VTK data ends after {len(tokens)} of {count} values", "unreadable")
            tokens.extend(self.data[self.pos:end].split())
            self.pos = end + 1
        return np.array(tokens[:count], dtype=np.float64 if dtype.kind == "f" else np.int64)


def _legacy_cells(flat: np.ndarray, source: str) -> list[np.ndarray]:
    """Cells of a legacy (before 5.0) cell list: each its point count n, then n point ids."""
    cells, i = [], 0
    while i < len(flat):
        n = int(flat[i])
        cell = flat[i + 1:i + 1 + n]
        if n < 0 or len(cell) != n:  # a negative count would never advance
            raise InputError(source, f"VTK cell of {n} points does not fit its cell list", "unreadable")
        cells.append(cell)
        i += 1 + n
    return cells


def read_vtk(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Legacy VTK POLYDATA, ASCII or BINARY, versions 2.0–5.1.

    Parsed here: meshio (maintained) reads legacy VTK but not its POLYDATA datasets, and the
    ``vtk`` wheel is a ~100 MB dependency for this one reader.
    """
    data = bytes(data)  # bytes methods for the text; a mesh is small
    head = data[:256].split(b"\n", 3)
    if len(head) < 4 or not head[0].startswith(b"# vtk DataFile Version"):
        raise InputError(source, "not a legacy VTK file (no '# vtk DataFile Version' header)", "unreadable")
    version = head[0].decode("latin-1").split("Version")[-1].strip()
    mode = head[2].strip().upper()
    if mode not in (b"ASCII", b"BINARY"):
        raise InputError(source, f"VTK storage {mode.decode('latin-1')!r}, expected ASCII or BINARY", "unreadable")
    cur = _VTKCursor(data, mode == b"BINARY", len(head[0]) + len(head[1]) + len(head[2]) + 3, source)
    dataset = (cur.line() or "").split()
    if dataset[:2] != ["DATASET", "POLYDATA"]:
        raise InputError(source, f"VTK {' '.join(dataset[1:2]) or 'dataset'} is not POLYDATA", "unreadable")
    points, faces = None, []
    try:
        while (line := cur.line()) is not None:
            words = line.split()
            key = words[0].upper()
            if key == "POINTS":
                n = int(words[1])
                points = cur.values(3 * n, words[2]).astype(np.float64).reshape(n, 3)
            elif key in ("POLYGONS", "VERTICES", "LINES", "TRIANGLE_STRIPS"):
                if version.startswith("5"):
                    n_off, n_conn = int(words[1]), int(words[2])
                    offsets = cur.values(n_off, cur.line().split()[1]).astype(np.int64)
                    conn = cur.values(n_conn, cur.line().split()[1]).astype(np.int64)
                    if len(offsets) and (offsets[0] != 0 or offsets[-1] != len(conn) or np.any(np.diff(offsets) < 0)):
                        raise InputError(source, "VTK cell offsets do not run from 0 up to the connectivity's end",
                                         "unreadable")
                    cells = [conn[a:b] for a, b in itertools.pairwise(offsets)]
                else:
                    cells = _legacy_cells(cur.values(int(words[2]), "int").astype(np.int64), source)
                if key == "POLYGONS":
                    faces.extend((c[0], c[k], c[k + 1]) for c in cells for k in range(1, len(c) - 1))
            elif key in ("POINT_DATA", "CELL_DATA", "FIELD"):
                break  # attributes follow; the geometry is complete
    except (ValueError, IndexError, AttributeError, OverflowError) as exc:
        raise InputError(source, f"malformed VTK ({exc})", "unreadable") from None
    if points is None:
        raise InputError(source, "VTK file has no POINTS", "unreadable")
    return points, _in_range(np.array(faces, dtype=np.int64).reshape(-1, 3), len(points), source) if faces else None


def read_mesh(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (V, 3) float64 in file order and triangles (F, 3) int64 or None, by file suffix."""
    name = source.lower()
    if name.endswith(".obj"):
        verts, faces = read_obj(data, source)
    elif name.endswith(".ply"):
        verts, faces = read_ply(data, source)
    elif name.endswith(".vtk"):
        verts, faces = read_vtk(data, source)
    else:
        raise InputError(source, "not a mesh file (.obj, .ply or .vtk expected)", "unreadable")
    if not np.isfinite(verts).all():
        raise InputError(source, "non-finite vertex coordinates (NaN or Inf)", "non_finite")
    return verts, faces


def write_obj(path_or_file, vertices: np.ndarray, faces: np.ndarray, with_uv_normals: bool = False) -> None:
    """Write an OBJ (a path: atomically). With ``with_uv_normals`` it carries ``vt``/``vn`` lines and ``f v/vt/vn``
    faces, as BIWI's original templates likely do."""
    out = io.StringIO()
    out.write("# written by fxh\n")
    np.savetxt(out, vertices, fmt="v %.6f %.6f %.6f")
    f1 = np.asarray(faces, dtype=np.int64) + 1
    if with_uv_normals:
        uv = (vertices[:, :2] - vertices[:, :2].min(0)) / np.ptp(vertices[:, :2], 0).clip(1e-12)
        np.savetxt(out, uv, fmt="vt %.6f %.6f")
        np.savetxt(out, np.tile([0.0, 0.0, 1.0], (len(vertices), 1)), fmt="vn %.1f %.1f %.1f")
        np.savetxt(out, np.repeat(f1, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")
    else:
        np.savetxt(out, f1, fmt="f %d %d %d")
    text = out.getvalue().encode()
    if hasattr(path_or_file, "write"):
        path_or_file.write(text)
    else:
        write_bytes(path_or_file, text)
