"""Order-exact mesh IO: ``.obj`` (read directly), ``.ply`` (trimesh), legacy ``.vtk`` (meshio).

Every reader returns the vertices exactly as stored, in file order, with nothing merged or
dropped: (V, 3) float64 in the file's units, and the triangles (F, 3) int64 (polygons fan-
triangulated) or None for point-only files.

OBJ is parsed here rather than with trimesh because trimesh drops unreferenced vertices and may
reorder them when ``vt``/``vn`` are present (FACTS.md §1), which would break the BIWI topology.
"""

from __future__ import annotations

import io

import numpy as np

from ..errors import InputError

MESH_SUFFIXES = (".obj", ".ply", ".vtk")


def _obj_index(token: str, n_vertices: int) -> int:
    i = int(token.split("/", 1)[0])
    return i - 1 if i > 0 else n_vertices + i


def read_obj(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    vertex_lines: list[bytes] = []
    polygons: list[list[bytes]] = []
    for line in data.splitlines():
        if line.startswith(b"v ") or line.startswith(b"v\t"):
            vertex_lines.append(line[2:])
        elif line.startswith(b"f ") or line.startswith(b"f\t"):
            polygons.append(line[2:].split())
    if not vertex_lines:
        raise InputError(source, "no 'v' lines: not an OBJ mesh", "unreadable")
    try:
        # 'v x y z [w | r g b]': the first three numbers are the position.
        verts = np.array([ln.split()[:3] for ln in vertex_lines], dtype=np.float64)
    except ValueError:
        raise InputError(source, "malformed 'v' line", "unreadable") from None
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise InputError(source, "a 'v' line has fewer than 3 coordinates", "unreadable")
    if not polygons:
        return verts, None
    n = len(verts)
    tris: list[tuple[int, int, int]] = []
    try:
        for poly in polygons:
            idx = [_obj_index(t.decode(), n) for t in poly]
            tris.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    except ValueError:
        raise InputError(source, "malformed 'f' line", "unreadable") from None
    faces = np.array(tris, dtype=np.int64).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        raise InputError(source, "a face refers to a vertex that does not exist", "unreadable")
    return verts, faces


def read_ply(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    import trimesh

    try:
        loaded = trimesh.load(io.BytesIO(data), file_type="ply", process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises many types on malformed files
        raise InputError(source, f"unreadable PLY: {exc}", "unreadable") from None
    verts = np.asarray(loaded.vertices, dtype=np.float64)
    faces = getattr(loaded, "faces", None)
    faces = None if faces is None or len(faces) == 0 else np.asarray(faces, dtype=np.int64)
    return verts, faces


def read_vtk(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    import meshio

    try:
        mesh = meshio.read(io.BytesIO(data), file_format="vtk")
    except Exception as exc:  # meshio raises ReadError, ValueError, struct errors...
        raise InputError(source, f"unreadable VTK: {exc}", "unreadable") from None
    verts = np.asarray(mesh.points, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] not in (2, 3):
        raise InputError(source, f"points have shape {verts.shape}", "unreadable")
    if verts.shape[1] == 2:
        verts = np.column_stack([verts, np.zeros(len(verts))])
    tris = []
    for block in mesh.cells:
        if block.type == "triangle":
            tris.append(np.asarray(block.data, dtype=np.int64))
        elif block.type in ("quad", "polygon"):
            d = np.asarray(block.data, dtype=np.int64)
            tris.extend(np.stack([d[:, 0], d[:, k], d[:, k + 1]], 1) for k in range(1, d.shape[1] - 1))
    faces = np.concatenate(tris) if tris else None
    return verts, faces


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
    """Write an OBJ. With ``with_uv_normals`` it carries ``vt``/``vn`` lines and ``f v/vt/vn``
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
        with open(path_or_file, "wb") as f:
            f.write(text)
