"""Export to the trainers' layout, loaded the way their loaders load it."""

import json
import os

import numpy as np
import pytest
import soundfile as sf

from fxh_cli.data import main
from fxh_data.io.safe_pickle import load_restricted
from fxh_data.reader import PreparedDataset

FACEXHUBERT = {"train": list(range(1, 37)) + list(range(41, 77)), "val": [37, 38, 77, 78],
               "test": [39, 40, 79, 80]}
CODETALKER_SUBJECTS = "F2 F3 F4 M3 M4 M5".split()
BIWI_SPLITS = {"train": range(1, 33), "val": range(33, 37), "test": range(37, 41)}  # FaceFormer's data_loader


def load_like_upstream(folder):
    """Walk wav/, match vertices_npy/, look the subject up in templates.pkl (FaceFormer's read_data)."""
    templates = load_restricted(open(os.path.join(folder, "templates.pkl"), "rb").read(), "templates.pkl")
    data = {}
    for root, _, files in os.walk(os.path.join(folder, "wav")):
        for f in sorted(files):
            if not f.endswith("wav"):
                continue
            key = f.replace("wav", "npy")
            subject = "_".join(key.split("_")[:-1])
            vpath = os.path.join(folder, "vertices_npy", key)
            if not os.path.exists(vpath):
                continue
            audio, rate = sf.read(os.path.join(root, f), dtype="float32")
            data[key] = {"audio": audio, "rate": rate, "template": templates[subject].reshape(-1),
                         "vertice": np.load(vpath, allow_pickle=False), "subject": subject,
                         "sentence": int(key.split(".")[0][-2:])}
    return data


@pytest.mark.parametrize("naming", ["faceXhubert", "codetalker"])
def test_export_loads_like_the_trainers_load_it(prepared, tmp_path, naming):
    out = str(tmp_path / "ff")
    assert main(["export", prepared, "-o", out, "--naming", naming, "--quiet"]) == 0
    data = load_like_upstream(out)
    m = json.load(open(os.path.join(prepared, "manifest.json")))
    ds = PreparedDataset(prepared)
    if naming == "faceXhubert":
        got = {split: sum(1 for v in data.values() if v["sentence"] in ids) for split, ids in FACEXHUBERT.items()}
        assert got == {split: len(keys) for split, keys in m["splits"]["faceXhubert"].items()}
    else:
        seen = [v for v in data.values() if v["subject"] in CODETALKER_SUBJECTS]
        got = {split: sum(1 for v in seen if v["sentence"] in ids) for split, ids in BIWI_SPLITS.items()}
        cts = m["splits"]["codetalker"]
        assert got == {"train": len(cts["train"]), "val": len(cts["val"]), "test": len(cts["test-A"])}
        assert all("_e" in k for k in data)
    for key, v in data.items():
        subject, name = key[:-4].split("_")
        sentence = int(name[1:]) + 40 if name.startswith("e") else int(name)
        s = ds[f"{subject}_{sentence:02d}"]
        np.testing.assert_array_equal(v["vertice"], np.asarray(s.vertices).reshape(len(s.vertices), -1))
        np.testing.assert_array_equal(v["audio"], s.audio)
        assert v["rate"] == 16000 and v["vertice"].shape[0] * 640 == len(v["audio"])
        np.testing.assert_array_equal(v["template"], s.template.reshape(-1))
    assert os.path.getsize(os.path.join(out, "templates", "BIWI.ply")) > 0
    assert len(open(os.path.join(out, "regions", "lve.txt")).read().split(",")) == 4996


def read_pc2(path):
    """PC2 by its spec (struct, not fxh's writer)."""
    import struct

    data = open(path, "rb").read()
    sig, version, points, start, rate, samples = struct.unpack("<12siiffi", data[:32])
    assert sig == b"POINTCACHE2\0" and version == 1 and rate == 1.0 and start == 0.0
    return np.frombuffer(data, "<f4", samples * points * 3, 32).reshape(samples, points, 3)


def read_mdd(path):
    import struct

    data = open(path, "rb").read()
    frames, points = struct.unpack(">ii", data[:8])
    times = np.frombuffer(data, ">f4", frames, 8)
    return times, np.frombuffer(data, ">f4", frames * points * 3, 8 + 4 * frames).reshape(frames, points, 3)


def test_point_caches_round_trip_with_their_rest_mesh(prepared, tmp_path):
    from fxh_data.io.mesh import read_obj

    ds = PreparedDataset(prepared)
    key = ds.keys()[2]
    s = ds[key]
    raw = ds.to_raw(s.subject, s.vertices)
    assert main(["export", prepared, "--format", "pc2", "--key", key, "-o", str(tmp_path / "a.pc2")]) == 0
    np.testing.assert_array_equal(read_pc2(tmp_path / "a.pc2"), raw.astype(np.float32))
    assert main(["export", prepared, "--format", "mdd", "--key", key, "-o", str(tmp_path / "b")]) == 0
    times, frames = read_mdd(tmp_path / "b.mdd")
    np.testing.assert_array_equal(frames, raw.astype(np.float32))
    np.testing.assert_allclose(times, np.arange(len(raw)) / 25.0, rtol=1e-7)
    assert open(tmp_path / "a.obj", "rb").read() == open(tmp_path / "b.obj", "rb").read()
    verts, faces = read_obj(open(tmp_path / "a.obj", "rb").read(), "a.obj")
    np.testing.assert_allclose(verts, ds.template(s.subject, raw=True), atol=1e-5)  # OBJ text, 6 decimals
    np.testing.assert_array_equal(faces, ds.faces)
    pred = tmp_path / "pred.npy"
    np.save(pred, raw.astype(np.float32)[:3])
    assert main(["export", prepared, "--format", "pc2", "--npy", str(pred), "--subject", s.subject,
                 "-o", str(tmp_path / "p.pc2")]) == 0
    np.testing.assert_array_equal(read_pc2(tmp_path / "p.pc2"), np.load(pred))


@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_mesh_frames_round_trip(prepared, tmp_path, fmt):
    from fxh_data.io.mesh import read_mesh

    ds = PreparedDataset(prepared)
    key = ds.keys()[0]
    raw = ds.to_raw(ds[key].subject, ds[key].vertices)
    out = tmp_path / "frames"
    assert main(["export", prepared, "--format", fmt, "--key", key, "-o", str(out)]) == 0
    files = sorted(n for n in os.listdir(out) if not n.startswith("."))  # the folder's .fxh-frames marker aside
    assert len(files) == len(raw) and files[0] == f"frame_00001.{fmt}"
    for i in (0, len(raw) - 1):
        verts, faces = read_mesh(open(out / files[i], "rb").read(), files[i])
        # OBJ is text with 6 decimals; PLY from trimesh is binary float64
        np.testing.assert_allclose(verts, raw[i], atol=1e-5 if fmt == "obj" else 0)
        np.testing.assert_array_equal(faces, ds.faces)


def test_import_from_the_trainers_layout_round_trips(prepared, tmp_path, capsys):
    exported = tmp_path / "ff"
    assert main(["export", prepared, "-o", str(exported), "--naming", "codetalker", "--quiet"]) == 0
    # damage one sequence and add an orphan recording: both reported, the rest imported
    bad = sorted(os.listdir(exported / "vertices_npy"))[0]
    np.save(exported / "vertices_npy" / bad, np.zeros((3, 7), np.float32))
    sf.write(str(exported / "wav" / "F1_e33.wav"), np.zeros(6400, np.float32) + 0.1, 16000)
    out = tmp_path / "imported"
    assert main(["prepare", "--from", "faceformer", str(exported), "-o", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    src, imp = PreparedDataset(prepared), PreparedDataset(str(out))
    bad_key = bad[:-4].split("_")[0] + "_" + str(int(bad[:-4].split("_e")[1]) + 40)
    emotional = {k for k in src.keys() if src[k].emotion == 1}
    assert set(imp.keys()) == emotional - {bad_key}
    skipped = {r["key"]: r["reason"] for r in imp.manifest["skipped"]}
    assert skipped[bad_key] == "unreadable" and skipped["F1_73"] == "missing_scan"
    assert f"skipped {bad_key}: unreadable" in printed
    for k in imp.keys():
        a, b = src[k], imp[k]
        # the exported (normalised) vertices are the import's raw units: its inverse gives them back
        np.testing.assert_allclose(imp.to_raw(b.subject, b.vertices), a.vertices, atol=1e-6)
        np.testing.assert_array_equal(b.audio, a.audio)
    assert imp.faces.shape == src.faces.shape  # faces from templates/BIWI.ply
    assert validate_ok(str(out))


def validate_ok(folder):
    from fxh_data.validate import validate

    return validate(folder).ok


@pytest.mark.parametrize("half", [True, False])
def test_vertex_animation_texture_round_trips(prepared, tmp_path, half):
    import struct

    import OpenEXR

    from fxh_data.vat import read_vat

    ds = PreparedDataset(prepared)
    key = ds.keys()[1]
    s = ds[key]
    raw = ds.to_raw(s.subject, s.vertices)
    rest = ds.template(s.subject, raw=True)
    out = tmp_path / "vat.exr"
    args = ["export", prepared, "--format", "exr", "--key", key, "-o", str(out)] + ([] if half else ["--float32"])
    assert main(args) == 0
    offsets, header = read_vat(str(out))
    expected = (raw - rest).astype(np.float32)
    if half:  # half precision: 11 significant bits
        np.testing.assert_allclose(offsets, expected, rtol=2 ** -11, atol=2 ** -24 * 4)
    else:
        np.testing.assert_array_equal(offsets, expected)
    with OpenEXR.File(str(out)) as f:
        h = f.header()
        pix = f.channels()["RGB"].pixels
        assert h["compression"] == OpenEXR.ZIP_COMPRESSION
        assert pix.dtype == (np.float16 if half else np.float32)
    # 23370 vertices wrap at 8192: 3 rows a frame
    assert pix.shape == (3 * len(raw), 8192, 3) and header["fxhRowsPerFrame"] == 3
    meta = json.load(open(tmp_path / "vat.json"))
    np.testing.assert_allclose(meta["bounds_min"], (raw - rest).min((0, 1)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(header["fxhBoundsMax"]), (raw - rest).max((0, 1)), rtol=1e-6)
    # the companion mesh: a glb whose TEXCOORD_1 looks each vertex up in frame 0
    glb = open(tmp_path / "vat.glb", "rb").read()
    magic, version, length = struct.unpack("<III", glb[:12])
    assert magic == 0x46546C67 and version == 2 and length == len(glb)
    jlen = struct.unpack("<I", glb[12:16])[0]
    doc = json.loads(glb[20:20 + jlen])
    binary = glb[20 + jlen + 8:]
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_1"]]
    view = doc["bufferViews"][acc["bufferView"]]
    uv1 = np.frombuffer(binary, "<f4", acc["count"] * 2, view["byteOffset"]).reshape(-1, 2)
    v = np.array([0, 8191, 8192, 23369])
    cols = np.floor(uv1[v, 0] * 8192).astype(int)
    rows = np.floor(uv1[v, 1] * pix.shape[0]).astype(int)
    np.testing.assert_array_equal(cols, v % 8192)
    np.testing.assert_array_equal(rows, v // 8192)
    frame = len(raw) - 1  # frame t: add t·R/H to v
    rows_t = np.floor((uv1[v, 1] + frame * 3 / pix.shape[0]) * pix.shape[0]).astype(int)
    np.testing.assert_allclose(pix[rows_t, cols].astype(np.float32), expected[frame, v], rtol=2 ** -10, atol=1e-6)
