"""Order-exact mesh reading (.obj, .ply, legacy .vtk ASCII and binary) and the meshseq corpus."""

import functools
import struct

import kit
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from kit import FUZZ, frames_around, mutated, noise_audio, obj_bytes, outcome, small_face

from fxh_data.assets import TOPOLOGY_PLY
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import InputError
from fxh_data.io.mesh import read_mesh
from fxh_data.prepare.pipeline import PrepareOptions, prepare

ply_ascii = functools.partial(kit.ply_ascii, scalar="double")  # coordinates read back exactly


def vtk_ascii(v, faces):
    lines = ["# vtk DataFile Version 3.0", "frame", "ASCII", "DATASET POLYDATA", f"POINTS {len(v)} double"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    lines += [f"POLYGONS {len(faces)} {4 * len(faces)}"] + [f"3 {a} {b} {c}" for a, b, c in faces.tolist()]
    return ("\n".join(lines) + "\n").encode()


def vtk_binary(v, faces):
    head = f"# vtk DataFile Version 3.0\nframe\nBINARY\nDATASET POLYDATA\nPOINTS {len(v)} float\n".encode()
    pts = struct.pack(f">{v.size}f", *np.asarray(v, np.float32).ravel().tolist())
    polys = f"\nPOLYGONS {len(faces)} {4 * len(faces)}\n".encode()
    conn = struct.pack(f">{4 * len(faces)}i", *np.column_stack([np.full(len(faces), 3), faces]).ravel().tolist())
    return head + pts + polys + conn + b"\n"


def vtk51_ascii(v, faces):
    lines = ["# vtk DataFile Version 5.1", "frame", "ASCII", "DATASET POLYDATA", f"POINTS {len(v)} double"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    lines += [f"POLYGONS {len(faces) + 1} {3 * len(faces)}", "OFFSETS vtktypeint64",
              " ".join(str(3 * i) for i in range(len(faces) + 1)), "CONNECTIVITY vtktypeint64",
              " ".join(str(i) for i in faces.ravel().tolist())]
    return ("\n".join(lines) + "\n").encode()



def test_obj_keeps_unreferenced_vertices_in_order():
    v, faces = small_face(n=12)
    # Only faces over the first 8 vertices: vertices 8–11 are unreferenced, vt/vn lines present.
    data = obj_bytes(v, faces[faces.max(1) < 8])
    got, f = read_mesh(data, "T.obj")
    np.testing.assert_array_equal(got, v)
    assert f.max() < 8


def test_ply_fixture_is_the_biwi_topology():
    with open(TOPOLOGY_PLY, "rb") as fh:
        v, f = read_mesh(fh.read(), "BIWI.ply")
    assert v.shape == (23370, 3) and f.shape == (46068, 3)


@pytest.mark.parametrize("writer, name, exact", [(vtk_ascii, "f.vtk", True), (vtk_binary, "f.vtk", False),
                                                 (vtk51_ascii, "f.vtk", True), (ply_ascii, "f.ply", True),
                                                 (obj_bytes, "f.obj", True)])
def test_formats_read_back_in_order(writer, name, exact):
    v, faces = small_face(n=40)
    got, f = read_mesh(writer(v, faces), name)
    np.testing.assert_array_equal(got, v if exact else v.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(f, faces)


def test_bad_mesh_is_one_line_error():
    with pytest.raises(InputError) as e:
        read_mesh(b"this is not a mesh", "M1/01/frame_001.vtk")
    assert str(e.value).startswith("M1/01/frame_001.vtk: ") and "\n" not in str(e.value)


def test_meshseq_corpus_prepares_exactly(tmp_path):
    root = tmp_path / "capture"
    template, faces = small_face(n=40)
    writers = {"vtk": vtk_ascii, "ply": ply_ascii, "obj": obj_bytes}
    sources = {}
    for i, (seq, fmt) in enumerate([("01", "vtk"), ("e01", "ply"), ("02", "obj")]):
        frames = frames_around(template, 9, seed=i).astype(np.float64)
        sources[seq] = frames
        d = root / "S1" / seq
        d.mkdir(parents=True)
        for t in reversed(range(9)):  # numbering, not listing order, decides
            (d / f"mesh{t + 1}.{fmt}").write_bytes(writers[fmt](frames[t], faces))
        (root / "audio").mkdir(exist_ok=True)
        (root / "audio" / f"S1_{seq}.flac").write_bytes(b"")
        import soundfile as sf
        sf.write(str(root / "audio" / f"S1_{seq}.flac"), noise_audio(9 / 25, 22050), 22050)
    (root / "templates").mkdir()
    (root / "templates" / "S1.ply").write_bytes(ply_ascii(template, faces))
    out = str(tmp_path / "ds")
    m = prepare([str(root)], out, PrepareOptions(corpus="meshseq", progress=False)).manifest
    assert m.counts.to_json() == {"input_sequences": 3, "written": 3, "skipped": 0}
    ds = PreparedDataset(out)
    for seq, frames in sources.items():
        key = "S1_" + ("41" if seq == "e01" else seq)
        raw = ds.to_raw("S1", ds[key].vertices)
        np.testing.assert_allclose(raw, frames[: len(raw)].astype(np.float32), rtol=0, atol=1e-6 * np.abs(frames).max())


# --- bulk text parsing: the values the readers before gave, bit for bit; errors naming the line ---------------
def ict_sized_obj(n: int = 26_719) -> tuple[bytes, np.ndarray, np.ndarray]:
    """An OBJ as ICT-FaceKit's head is written: ``%.6f`` numbers, vt/vn lines, ``f v/vt/vn`` quads."""
    rng = np.random.default_rng(7)
    v = rng.normal(0, 8, (n, 3))
    quads = np.stack([rng.permutation(n) for _ in range(4)], axis=1)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v.tolist()] + ["vt 0.5 0.5"] * n + ["vn 0 0 1"] * n
    lines += ["f " + " ".join(f"{i}/{i}/{i}" for i in q) for q in (quads + 1).tolist()]
    expected = np.array([[float(f"{c:.6f}") for c in row] for row in v.tolist()])
    return ("\n".join(lines) + "\n").encode(), expected, quads


def test_an_ict_sized_quad_obj_reads_exactly_and_fans_each_quad():
    data, expected, quads = ict_sized_obj()
    v, f = read_mesh(data, "head.obj")
    assert v.tobytes() == expected.tobytes()  # bit for bit what float() reads from each number
    np.testing.assert_array_equal(f[0::2], quads[:, [0, 1, 2]])
    np.testing.assert_array_equal(f[1::2], quads[:, [0, 2, 3]])
    frame, none = read_mesh(data, "head.obj", faces=False)
    assert none is None and frame.tobytes() == expected.tobytes()


def test_the_biwi_ply_reads_as_trimesh_read_it():
    import trimesh

    with open(TOPOLOGY_PLY, "rb") as fh:
        data = fh.read()
    ref = trimesh.load(TOPOLOGY_PLY, process=False, maintain_order=True)
    v, f = read_mesh(data, "BIWI.ply")
    assert v.tobytes() == np.asarray(ref.vertices, np.float64).tobytes()
    np.testing.assert_array_equal(f, ref.faces)
    assert read_mesh(data, "BIWI.ply", faces=False)[1] is None


def test_obj_mixed_polygons_and_styles_fan_in_file_order():
    data = (b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 2 2\r\nvt 0 0\n"
            b"f 1/1 2/1 3/1 4/1\nf 2//1 3//1 5//1\ng x\nf -1 -2 -3 -4 -5\nf 1 2\n")
    v, f = read_mesh(data, "m.obj")
    assert v.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 2, 2]]
    assert f.tolist() == [[0, 1, 2], [0, 2, 3], [1, 2, 4], [4, 3, 2], [4, 2, 1], [4, 1, 0]]


def test_obj_negative_indices_count_back_from_the_vertices_above_their_face():
    # Two objects, each indexed relatively (as Blender's and MeshLab's per-object exports do): -1 is
    # the last 'v' line above the 'f' line, not the file's last vertex.
    data = b"o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\no b\nv 0 0 1\nv 1 0 1\nv 0 1 1\nf -3 -2 -1\nf -6 -5 -4\n"
    v, f = read_mesh(data, "two.obj")
    assert len(v) == 6 and f.tolist() == [[0, 1, 2], [3, 4, 5], [0, 1, 2]]
    with pytest.raises(InputError) as e:
        read_mesh(b"v 0 0 0\nv 1 0 0\nf -3 -2 -1\nv 0 1 0\n", "early.obj")  # -3 before a third vertex exists
    assert str(e.value) == "early.obj: line 3: a face refers to a vertex that does not exist"


@pytest.mark.parametrize("data, message", [
    (b"v 1 2\nv 3 4 5 6\n", "line 1: a 'v' line has fewer than 3 coordinates"),  # once read as 2 vertices
    (b"# c\nv 1 2 3\nv 1 2 x\n", "line 3: malformed 'v' line"),
    (b"v 1 2 3\nv 1 2 3\nv 1 2 3\nf 1 2 3\n\nf 1 2 x/1\n", "line 6: malformed 'f' line"),
    (b"v 1 2 3\nv 1 2 3\nv 1 2 3\nf 1 2 3\nf 1 /2 3\n", "line 5: malformed 'f' line (a vertex token without its "
                                                         "vertex index)"),
    (b"v 1 2 3\nv 1 2 3\nv 1 2 3\nf 1 2 3\nf 1 2 4\n", "line 5: a face refers to a vertex that does not exist"),
    (b"v 1 2 3\nv 1 2 3\nv 1 2 3\nf 1 2 99999999999999999999999\n", "line 4: malformed 'f' line"),
])
def test_a_malformed_obj_line_is_named(data, message):
    with pytest.raises(InputError) as e:
        read_mesh(data, "S1/frame_001.obj")
    assert str(e.value) == f"S1/frame_001.obj: {message}"


def ply_binary(order: str) -> tuple[bytes, np.ndarray]:
    """A binary PLY of 4 vertices whose x y z stand among other properties (normals first, colour
    between, float64 y), a triangle and a quad; and the vertices it holds."""
    v = np.array([[0.1, 0.2, 0.3], [1.5, -2.25, 3.0], [7.0, 8.0, 9.5], [-1e-3, 1e3, 0.0]])
    rows = np.zeros(4, [("nx", order + "f4"), ("x", order + "f4"), ("red", "u1"), ("y", order + "f8"),
                        ("z", order + "f4")])
    rows["nx"], rows["x"], rows["red"], rows["y"], rows["z"] = 1, v[:, 0], 200, v[:, 1], v[:, 2]
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    head = (f"ply\nformat {fmt} 1.0\ncomment x\nelement vertex 4\nproperty float nx\nproperty float x\n"
            "property uchar red\nproperty double y\nproperty float z\nelement face 2\n"
            "property list uchar int vertex_indices\nend_header\n").encode()
    faces = b"\x03" + np.array([0, 1, 2], order + "i4").tobytes() + b"\x04" + np.arange(4, dtype=order + "i4").tobytes()
    expected = np.column_stack([v[:, 0].astype(np.float32), v[:, 1], v[:, 2].astype(np.float32)]).astype(np.float64)
    return head + rows.tobytes() + faces, expected


@pytest.mark.parametrize("order", ["<", ">"])
def test_a_binary_ply_with_other_properties_and_mixed_faces_reads_exactly(order):
    data, expected = ply_binary(order)
    v, f = read_mesh(data, "t.ply")
    assert v.tobytes() == expected.tobytes()
    assert f.tolist() == [[0, 1, 2], [0, 1, 2], [0, 2, 3]]
    assert read_mesh(data, "t.ply", faces=False)[0].tobytes() == expected.tobytes()


def test_an_ascii_ply_float_reads_as_its_binary_twin():
    v, faces = small_face(n=40)
    data = ply_ascii(v, faces).replace(b"property double", b"property float")
    got, f = read_mesh(data, "t.ply")
    assert got.tobytes() == v.astype(np.float32).astype(np.float64).tobytes()  # what trimesh read too
    np.testing.assert_array_equal(f, faces)


@pytest.mark.parametrize("binary", [False, True])
def test_a_ply_header_claiming_a_billion_vertices_in_1kb_is_one_line(binary):
    v, faces = small_face(n=12)
    data = ply_ascii(v, faces) if not binary else ply_binary("<")[0]
    count = b"element vertex 12\n" if not binary else b"element vertex 4\n"
    with pytest.raises(InputError) as e:
        read_mesh(data.replace(count, b"element vertex 1000000000\n"), "t.ply")
    assert "declares 10000000" in str(e.value) and "\n" not in str(e.value)


def test_a_ply_comment_naming_end_header_does_not_end_the_header():
    data = (b"ply\nformat ascii 1.0\ncomment written before end_header by hand\nelement vertex 1\n"
            b"property float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n")
    v, f = read_mesh(data, "c.ply")
    assert v.tolist() == [[1, 2, 3]] and f is None


def test_a_malformed_ascii_ply_number_names_its_line():
    v, faces = small_face(n=5)
    lines = ply_ascii(v, faces).split(b"\n")
    lines[11] = b"1.0 oops 2.0"  # the header's 9 lines, then the third vertex
    with pytest.raises(InputError) as e:
        read_mesh(b"\n".join(lines), "t.ply")
    assert str(e.value) == "t.ply: line 12: malformed number in 'vertex' row 2"


@pytest.mark.parametrize("header, message", [
    ("element vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty float x\n",
     "element 'vertex' names a property twice"),
    ("element vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement vertex 1\nproperty float x\n",
     "its header names an element twice"),
    ("element vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\n"
     "property list uchar float vertex_indices\n", "its face lists hold floats, not vertex indices"),
])
def test_a_ply_header_that_cannot_be_read_one_way_is_refused(header, message):
    data = f"ply\nformat ascii 1.0\n{header}end_header\n1 2 3\n3 0 0 0\n".encode()
    with pytest.raises(InputError) as e:
        read_mesh(data, "t.ply")
    assert str(e.value) == f"t.ply: unreadable PLY: {message}"


@pytest.mark.parametrize("name, data", [("f.obj", b"v 1 2 3\nv 4 5 6\nv 7 8 9\nf 1 2 x\n"),
                                        ("f.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\n"
                                                  b"property double y\nproperty double z\nelement face 1\n"
                                                  b"property list uchar int vertex_indices\nend_header\n"
                                                  b"1 2 3\n4 5 6\n7 8 9\n3 0 1 x\n")])
def test_a_frame_is_read_without_its_faces(name, data):
    with pytest.raises(InputError):
        read_mesh(data, name)  # as a template: its faces are read, and one is malformed
    v, f = read_mesh(data, name, faces=False)  # as a frame (the template's topology is the sequence's)
    assert v.tolist() == [[1, 2, 3], [4, 5, 6], [7, 8, 9]] and f is None


def test_a_crlf_obj_reads_as_its_lf_twin():
    data, expected, quads = ict_sized_obj(n=50)
    v, f = read_mesh(data.replace(b"\n", b"\r\n"), "head.obj")
    assert v.tobytes() == expected.tobytes() and f.tolist() == read_mesh(data, "head.obj")[1].tolist()
    # classic Mac OS ends lines with a bare \r: each is a line, as are \n and \r\n
    v, f = read_mesh(b"v 0 0 0\rv 1 0 0\r\nv 0 1 0\rf 1 2 3\r", "old-mac.obj")
    assert v.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]] and f.tolist() == [[0, 1, 2]]


def test_a_utf8_byte_order_mark_is_no_text():
    data, expected, _ = ict_sized_obj(n=50)
    v, f = read_mesh(b"\xef\xbb\xbf" + data, "head.obj")
    assert v.tobytes() == expected.tobytes() and f.tolist() == read_mesh(data, "head.obj")[1].tolist()


# --- OBJ and VTK ------------------------------------------------------------------------------
FACE_V, FACE_F = small_face(n=6)


number = st.one_of(st.floats(-1e6, 1e6, width=32).map(repr), st.integers(-1000, 1000).map(str),
                   st.floats(width=32).map(repr), st.integers(-10**25, 10**25).map(str),
                   st.sampled_from(["x", "1e999", "-", "nan", "0x10", ""]))


obj_index = st.builds(lambda i, tail: f"{i}{tail}", st.integers(-3, 6) | st.integers(-10**25, 10**25),
                      st.sampled_from(["", "/1", "//1", "/1/1", "/", "/x"]))


obj_line = st.one_of(st.lists(number, min_size=3, max_size=4).map(lambda xs: " ".join(["v", *xs])),
                     st.lists(number, max_size=5).map(lambda xs: " ".join(["v", *xs])),
                     st.lists(obj_index, max_size=5).map(lambda xs: " ".join(["f", *xs])),
                     st.sampled_from(["vt 0.5 0.5", "vn 0 0 1", "# comment", "", "o face", "v", "f"]))


def check_mesh(got) -> None:
    if isinstance(got, InputError):
        return
    verts, faces = got
    assert verts.dtype == np.float64 and verts.ndim == 2 and verts.shape[1] == 3 and np.isfinite(verts).all()
    assert faces is None or (faces.dtype == np.int64 and faces.shape[1:] == (3,) and
                             (faces.size == 0 or 0 <= faces.min() <= faces.max() < len(verts)))


@FUZZ
@given(st.one_of(st.lists(obj_line, max_size=12).map(lambda ls: "\n".join(ls).encode()),
                 mutated(obj_bytes(FACE_V, FACE_F)), st.binary(max_size=200)))
@example(b"v 1 2 3\nv 1 2 3\nv 1 2 3\nf 1 2 99999999999999999999999\n")
def test_read_obj(data):
    check_mesh(outcome(read_mesh, data, "t.obj"))


def test_valid_obj_reads_exactly():
    verts, faces = outcome(read_mesh, obj_bytes(FACE_V, FACE_F), "t.obj")
    np.testing.assert_array_equal(verts, FACE_V)
    np.testing.assert_array_equal(faces, FACE_F)


def vtk_bytes(verts: np.ndarray, faces: np.ndarray, binary: bool) -> bytes:
    """Legacy VTK 3.0 POLYDATA, ASCII or big-endian binary, written here."""
    head = (f"# vtk DataFile Version 3.0\nt\n{'BINARY' if binary else 'ASCII'}\nDATASET POLYDATA\n"
            f"POINTS {len(verts)} double\n")
    cells = np.column_stack([np.full(len(faces), 3), faces])
    polys = f"\nPOLYGONS {len(faces)} {cells.size}\n"
    if binary:
        return head.encode() + verts.astype(">f8").tobytes() + polys.encode() + cells.astype(">i4").tobytes() + b"\n"
    return (head + "\n".join(" ".join(repr(x) for x in row) for row in verts.tolist()) + polys
            + "\n".join(" ".join(map(str, row)) for row in cells.tolist()) + "\n").encode()


vtk_count = st.one_of(st.integers(-3, 12), st.integers(-2**63, 2**63).map(str), st.sampled_from(["x", "1.5"])).map(str)


@st.composite
def vtk_text(draw) -> bytes:
    """A legacy VTK header, then sections with any counts and types and any values."""
    version = draw(st.sampled_from(["2.0", "3.0", "5.1"]))
    mode = draw(st.sampled_from(["ASCII", "BINARY", "XML"]))
    lines = [f"# vtk DataFile Version {version}", "t", mode, draw(st.sampled_from(["DATASET POLYDATA", "DATASET X"]))]
    for _ in range(draw(st.integers(0, 4))):
        key = draw(st.sampled_from(["POINTS", "POLYGONS", "VERTICES", "LINES", "OFFSETS", "CONNECTIVITY",
                                    "POINT_DATA", "FIELD"]))
        words = draw(st.lists(vtk_count, max_size=2)) + [draw(st.sampled_from(["float", "double", "int",
                                                                                "vtktypeint64", "char", ""]))]
        lines += [" ".join([key, *words]), " ".join(draw(st.lists(number, max_size=12)))]
    tail = draw(st.binary(max_size=48)) if mode == "BINARY" else b""
    return "\n".join(lines).encode() + b"\n" + tail


@FUZZ
@given(st.one_of(vtk_text(), mutated(vtk_bytes(FACE_V, FACE_F, False)), mutated(vtk_bytes(FACE_V, FACE_F, True))))
@example(b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n1 2 3 4 5 6 7 8 9\n"
         b"POLYGONS 1 4\n-1 0 1 2\n")
def test_read_vtk(data):
    check_mesh(outcome(read_mesh, data, "t.vtk"))


@pytest.mark.parametrize("section", ["POINTS -1 float\n1 2 3\n", "POINTS 3 float\n1 2 3 4 5 6 7 8 9\nPOLYGONS 1 -4\n"])
def test_a_negative_vtk_count_is_malformed_not_empty(section):
    got = outcome(read_mesh, b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\n" + section.encode(), "t.vtk")
    assert isinstance(got, InputError) and "negative" in got.message


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("suffix", ["vtk", "ply"])
def test_valid_vtk_and_ply_read_exactly(suffix, binary):
    data = (vtk_bytes if suffix == "vtk" else ply_bytes)(FACE_V, FACE_F, binary)
    verts, faces = outcome(read_mesh, data, f"t.{suffix}")
    np.testing.assert_array_equal(verts, FACE_V)
    np.testing.assert_array_equal(faces, FACE_F)


# --- PLY (read by trimesh, its header checked first) -------------------------------------------
def ply_bytes(verts: np.ndarray, faces: np.ndarray, binary: bool) -> bytes:
    """A PLY written here: ASCII, or binary little-endian (float64 x y z, uchar-int face lists)."""
    head = (f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex {len(verts)}\n"
            "property double x\nproperty double y\nproperty double z\n"
            f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    if binary:
        rows = b"".join(b"\x03" + struct.pack("<3i", *f) for f in faces.tolist())
        return head + verts.astype("<f8").tobytes() + rows
    return head + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in verts.tolist()).encode() + \
        "".join(f"3 {a} {b} {c}\n" for a, b, c in faces.tolist()).encode()


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("element, count", [("vertex", len(FACE_V)), ("face", len(FACE_F))])
def test_a_ply_header_claiming_more_rows_than_bytes_is_refused_before_trimesh(binary, element, count):
    data = ply_bytes(FACE_V, FACE_F, binary).replace(f"element {element} {count}\n".encode(),
                                                     f"element {element} 4000000000\n".encode())
    got = outcome(read_mesh, data, "t.ply")
    assert isinstance(got, InputError) and "4000000" in got.message


def test_a_truncated_ascii_ply_is_an_error_not_fewer_vertices():
    data = ply_bytes(FACE_V, np.zeros((0, 3), int), False)
    got = outcome(read_mesh, data[:data.rindex(b"\n", 0, -1) + 1], "t.ply")
    assert isinstance(got, InputError) and "declares 6 vertices" in got.message


@settings(FUZZ, max_examples=100)
@given(st.one_of(mutated(ply_bytes(FACE_V, FACE_F, False)), mutated(ply_bytes(FACE_V, FACE_F, True))))
def test_read_ply(data):
    check_mesh(outcome(read_mesh, data, "t.ply"))


QUAD_PLY = (b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty uchar red\nproperty float x\n"
            b"property double y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
            + np.zeros(4, [("red", "u1"), ("x", ">f4"), ("y", ">f8"), ("z", ">f4")]).tobytes()
            + b"\x04" + np.arange(4, dtype=">i4").tobytes() + b"\x03" + np.arange(3, dtype=">i4").tobytes())


ply_type = st.sampled_from(["char", "uchar", "short", "int", "uint", "float", "double", "float64", "int128", ""])


@st.composite
def ply_text(draw) -> bytes:
    """A PLY header of any elements (any counts, huge ones too), properties and lists of any
    types, then ASCII numbers or binary bytes."""
    fmt = draw(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian", "xml"]))
    lines = ["ply", f"format {fmt} 1.0"]
    for _ in range(draw(st.integers(0, 3))):
        count = draw(st.integers(0, 6) | st.integers(0, 10**12) | st.just(-1))
        lines.append(f"element {draw(st.sampled_from(['vertex', 'face', 'edge']))} {count}")
        for _ in range(draw(st.integers(0, 4))):
            name = draw(st.sampled_from(["x", "y", "z", "vertex_indices", "nx", "x"]))
            if draw(st.booleans()):
                lines.append(f"property list {draw(ply_type)} {draw(ply_type)} {name}")
            else:
                lines.append(f"property {draw(ply_type)} {name}")
    body = (" ".join(draw(st.lists(number, max_size=24))) + "\n").encode() if fmt == "ascii" else \
        draw(st.binary(max_size=96))
    return ("\n".join(lines) + "\nend_header\n").encode() + body


@settings(FUZZ, max_examples=200)
@given(st.one_of(ply_text(), mutated(QUAD_PLY), mutated(ply_bytes(FACE_V, FACE_F, False))), st.booleans())
def test_read_ply_any_header_and_frames(data, faces):
    check_mesh(outcome(read_mesh, data, "t.ply", faces))


@settings(FUZZ, max_examples=200)
@given(st.one_of(st.lists(obj_line, max_size=12).map(lambda ls: "\r\n".join(ls).encode()),
                 mutated(obj_bytes(FACE_V, FACE_F))))
def test_read_obj_frames(data):
    check_mesh(outcome(read_mesh, data, "t.obj", False))


def test_the_quad_ply_reads_exactly():
    verts, faces = outcome(read_mesh, QUAD_PLY, "t.ply")
    assert verts.tolist() == [[0, 0, 0]] * 4 and faces.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 2]]
