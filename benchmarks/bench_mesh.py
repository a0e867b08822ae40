"""Benchmark: reading text and binary mesh frames (fxh_data.io.mesh) against the reader before
(copied below, labelled ``before``: the OBJ regexes and trimesh for PLY), ``trimesh.load`` and
``np.load`` of the same vertices as one ``.npy``.

The meshes: ICT-FaceKit's size (26,719 vertices, ~26,400 quads, ``vt``/``vn`` lines and
``f v/vt/vn`` faces in the OBJ; the same quads in the PLYs: ASCII, binary little-endian with
float32 x y z and normals, binary big-endian with float64 x y z), numbers written as exporters
write them (``%.6f``); and the real BIWI-topology template (binary PLY, triangles) when the
fixture is there. ``frame`` is what a corpus reads per frame (``faces=False``: the topology is
the template's), ``mesh`` what a template read gets (vertices and triangles).

Per file: the best of ``--repeat`` reads (this process' CPU time), in ms and MB/s of the mesh
file (for ``np.load`` too: the same vertices' text over its time), and each reader's time over
the new frame read's (>1: slower than it). Before the timings, every reader's vertices are checked
bit-identical to the ``before`` reader's (and the triangles equal, where both give them).

    python benchmarks/bench_mesh.py [--repeat 7] [--fixture /work/shared/fixtures/biwi_topology.ply]
"""

from __future__ import annotations

import argparse
import io
import os
import re
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

from fxh_data.errors import InputError  # noqa: E402
from fxh_data.io.mesh import read_mesh  # noqa: E402

ICT_VERTICES = 26_719
ICT_QUADS = 26_384
FIXTURE = "/work/shared/fixtures/biwi_topology.ply"


# --- before: fxh_data/io/mesh.py's readers as they were (commit 7741f09), the baseline ------------------------
_OBJ_V = re.compile(rb"^v[ \t]+([^\r\n]*)", re.M)
_OBJ_F = re.compile(rb"^f[ \t]+([^\r\n]*)", re.M)
_PLY_ELEMENT = re.compile(rb"^element[ \t]+(\S+)[ \t]+([0-9]{1,20})[ \t]*\r?$", re.M)


def _before_obj_faces(f_lines: list[bytes], source: str) -> np.ndarray:
    try:
        joined = b" ".join(f_lines)
        n_tokens = len(joined.split())
        k = f_lines[0].split()[0].count(b"/") + 1
        if n_tokens == 3 * len(f_lines) and joined.count(b"/") == (k - 1) * n_tokens:
            flat = np.array(joined.replace(b"//", b"/0/").replace(b"/", b" ").split(), dtype=np.int64)
            return flat.reshape(-1, 3, k)[:, :, 0]
        polys = [[int(t.split(b"/", 1)[0]) for t in ln.split()] for ln in f_lines]
        tris = [(p[0], p[k], p[k + 1]) for p in polys for k in range(1, len(p) - 1)]
        return np.array(tris, dtype=np.int64).reshape(-1, 3)
    except (ValueError, IndexError, OverflowError):
        raise InputError(source, "malformed 'f' line", "unreadable") from None


def _before_in_range(faces: np.ndarray, n_vertices: int, source: str) -> np.ndarray:
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise InputError(source, "a face refers to a vertex that does not exist", "unreadable")
    return faces


def before_read_obj(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    v_lines = _OBJ_V.findall(data)
    if not v_lines:
        raise InputError(source, "no 'v' lines: not an OBJ mesh", "unreadable")
    try:
        tokens = b" ".join(v_lines).split()
        if len(tokens) == 3 * len(v_lines):
            verts = np.array(tokens, dtype=np.float64).reshape(-1, 3)
        else:
            verts = np.array([ln.split()[:3] for ln in v_lines], dtype=np.float64)
    except ValueError:
        raise InputError(source, "malformed 'v' line", "unreadable") from None
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise InputError(source, "a 'v' line has fewer than 3 coordinates", "unreadable")
    f_lines = _OBJ_F.findall(data)
    if not f_lines:
        return verts, None
    n = len(verts)
    faces = _before_obj_faces(f_lines, source)
    return verts, _before_in_range(np.where(faces > 0, faces - 1, faces + n), n, source)


def before_read_ply(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    import trimesh

    data = bytes(data)
    end = data.find(b"end_header")
    if end < 0:
        raise InputError(source, "unreadable PLY: no end_header", "unreadable")
    counts = {name: int(n) for name, n in _PLY_ELEMENT.findall(data[:end])}
    if sum(counts.values()) > len(data) - end:
        raise InputError(source, "PLY header declares more rows than its bytes can hold", "unreadable")
    declared = counts.get(b"vertex", 0)
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type="ply", process=False, maintain_order=True)
    except Exception as exc:
        raise InputError(source, f"unreadable PLY: {exc}", "unreadable") from None
    verts = np.asarray(loaded.vertices, dtype=np.float64)
    if len(verts) != declared:
        raise InputError(source, f"PLY header declares {declared} vertices, the file holds {len(verts)}", "unreadable")
    faces = getattr(loaded, "faces", None)
    if faces is None or len(faces) == 0:
        return verts, None
    return verts, _before_in_range(np.asarray(faces, dtype=np.int64), len(verts), source)


# --- the meshes ----------------------------------------------------------------------------------------------
def ict_like(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (V, 3) in cm as ``%.6f`` would round them, uv (V, 2), normals (V, 3), quads (Q, 4)."""
    rng = np.random.default_rng(seed)
    verts = np.round(rng.normal(0, 8, (ICT_VERTICES, 3)), 6)
    uv = np.round(rng.random((ICT_VERTICES, 2)), 6)
    normals = rng.normal(size=(ICT_VERTICES, 3))
    normals = np.round(normals / np.linalg.norm(normals, axis=1, keepdims=True), 6)
    quads = np.stack([rng.permutation(ICT_VERTICES)[:ICT_QUADS] for _ in range(4)], axis=1)
    return verts, uv, normals, quads


def obj_text(verts, uv, normals, quads) -> bytes:
    out = io.StringIO()
    out.write("# ICT-FaceKit-sized head\nmtllib head.mtl\n")
    np.savetxt(out, verts, fmt="v %.6f %.6f %.6f")
    np.savetxt(out, uv, fmt="vt %.6f %.6f")
    np.savetxt(out, normals, fmt="vn %.6f %.6f %.6f")
    out.write("usemtl skin\ns 1\n")
    np.savetxt(out, np.repeat(quads + 1, 3, axis=1), fmt="f" + " %d/%d/%d" * 4)
    return out.getvalue().encode()


def ply_header(fmt: str, n: int, quads: int, vertex_props: list[tuple[str, str]]) -> bytes:
    props = "".join(f"property {t} {name}\n" for name, t in vertex_props)
    return (f"ply\nformat {fmt} 1.0\ncomment ICT-FaceKit-sized head\nelement vertex {n}\n{props}"
            f"element face {quads}\nproperty list uchar int vertex_indices\nend_header\n").encode()


def ply_ascii(verts, normals, quads) -> bytes:
    out = io.StringIO()
    np.savetxt(out, np.hstack([verts, normals]), fmt="%.6f")
    np.savetxt(out, np.column_stack([np.full(len(quads), 4), quads]), fmt="%d")
    props = [("x", "float"), ("y", "float"), ("z", "float"), ("nx", "float"), ("ny", "float"), ("nz", "float")]
    return ply_header("ascii", len(verts), len(quads), props) + out.getvalue().encode()


def ply_binary(verts, normals, quads, order: str, coord: str) -> bytes:
    """Binary PLY: x y z as ``coord`` ('f4' or 'f8'), float32 normals, uchar-int quads."""
    props = [(c, "float" if coord == "f4" else "double") for c in "xyz"] + [(c, "float") for c in ("nx", "ny", "nz")]
    rows = np.zeros(len(verts), [(c, order + coord) for c in "xyz"] + [(c, order + "f4") for c in ("nx", "ny", "nz")])
    for i, c in enumerate("xyz"):
        rows[c], rows["n" + c] = verts[:, i], normals[:, i]
    faces = np.zeros(len(quads), [("n", "u1"), ("v", order + "i4", (4,))])
    faces["n"], faces["v"] = 4, quads
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    return ply_header(fmt, len(verts), len(quads), props) + rows.tobytes() + faces.tobytes()


def best_ms(fn, repeat: int) -> float:
    """The least CPU time (ms) of this process over ``repeat`` calls: every reader is single-threaded,
    and CPU time holds still on a machine others share, where wall time does not."""
    times = []
    for _ in range(repeat):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return 1e3 * min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--fixture", default=FIXTURE, help="the real BIWI-topology binary PLY (skipped if absent)")
    args = ap.parse_args()
    import trimesh

    verts, uv, normals, quads = ict_like()
    files = {"ICT-size OBJ (quads, vt/vn)": ("head.obj", obj_text(verts, uv, normals, quads)),
             "ICT-size ASCII PLY (quads)": ("head.ply", ply_ascii(verts, normals, quads)),
             "ICT-size binary PLY <f4": ("head.ply", ply_binary(verts, normals, quads, "<", "f4")),
             "ICT-size binary PLY >f8": ("head.ply", ply_binary(verts, normals, quads, ">", "f8"))}
    if os.path.exists(args.fixture):
        with open(args.fixture, "rb") as f:
            files["BIWI template, binary PLY (triangles)"] = ("BIWI.ply", f.read())
    print(f"machine: {machine()}; trimesh {trimesh.__version__}")
    print(f"best of {args.repeat} reads (CPU time), from memory; ratio = time / the new frame read's\n")
    print(f"{'file':40s} {'MB':>6s}  {'reader':30s} {'ms':>9s} {'MB/s':>8s} {'ratio':>7s}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, (name, data) in files.items():
            before = before_read_obj if name.endswith(".obj") else before_read_ply
            ref_v, ref_f = before(data, name)
            new_v, new_f = read_mesh(data, name)
            frame_v, frame_f = read_mesh(data, name, faces=False)
            assert new_v.tobytes() == ref_v.tobytes() == frame_v.tobytes() and frame_f is None, label
            if name.endswith(".obj") or "triangles" in label:  # trimesh splits PLY quads its own way
                np.testing.assert_array_equal(new_f, ref_f)
            else:  # the same triangles: fan (0 1 2) (0 2 3) per quad against trimesh's all (0 1 2), then all (2 3 0)
                half = len(ref_f) // 2
                np.testing.assert_array_equal(new_f[0::2], ref_f[:half])
                np.testing.assert_array_equal(new_f[1::2], np.roll(ref_f[half:], 1, axis=1))
            npy = os.path.join(tmp, "frame.npy")
            np.save(npy, ref_v)
            suffix = name.rsplit(".", 1)[1]
            readers = {"fxh frame (faces=False)": lambda d=data, n=name: read_mesh(d, n, faces=False),
                       "fxh mesh": lambda d=data, n=name: read_mesh(d, n),
                       "before (7741f09)": lambda d=data, n=name, b=before: b(d, n),
                       "trimesh.load": lambda d=data, s=suffix: trimesh.load(io.BytesIO(d), file_type=s, process=False,
                                                                             maintain_order=True),
                       "np.load (.npy, from disk)": lambda p=npy: np.load(p)}
            times = {reader: best_ms(fn, args.repeat) for reader, fn in readers.items()}
            base = times["fxh frame (faces=False)"]
            mb = len(data) / 1e6
            for i, (reader, ms) in enumerate(times.items()):
                print(f"{label if i == 0 else '':40s} {f'{mb:.2f}' if i == 0 else '':>6s}  {reader:30s} {ms:9.2f} "
                      f"{mb / ms * 1e3:8.1f} {ms / base:7.2f}")
            print()


if __name__ == "__main__":
    main()
