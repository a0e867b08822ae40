"""Order-exact mesh reading (.obj, .ply, legacy .vtk ASCII and binary) and the meshseq corpus."""

import struct

import numpy as np
import pytest
from kit import frames_around, noise_audio, obj_bytes, small_face

from fxh_data.assets import TOPOLOGY_PLY
from fxh_data.errors import InputError
from fxh_data.io.mesh import read_mesh
from fxh_data.prepare import PrepareOptions, prepare
from fxh_data.reader import PreparedDataset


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


def ply_ascii(v, faces):
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
            f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    return (head + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in v.tolist())
            + "".join(f"3 {a} {b} {c}\n" for a, b, c in faces.tolist())).encode()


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
    assert m["counts"] == {"input_sequences": 3, "written": 3, "skipped": 0}
    ds = PreparedDataset(out)
    for seq, frames in sources.items():
        key = "S1_" + ("41" if seq == "e01" else seq)
        raw = ds.to_raw("S1", ds[key].vertices)
        np.testing.assert_allclose(raw, frames[: len(raw)].astype(np.float32), rtol=0, atol=1e-6 * np.abs(frames).max())
