"""Export to the trainers' layout, loaded the way their loaders load it."""

import glob
import io
import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import soundfile as sf
import trimesh

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.io.safe_pickle import load_restricted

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
        np.testing.assert_array_equal(v["audio"], s.audio_full)  # the whole recording, as the trainers encode it
        assert v["rate"] == 16000 and len(v["audio"]) >= v["vertice"].shape[0] * 640
        np.testing.assert_array_equal(v["template"], s.template.reshape(-1))
    assert os.path.getsize(os.path.join(out, "templates", "BIWI.ply")) > 0
    assert len(open(os.path.join(out, "regions", "lve.txt")).read().split(",")) == 4996


# Each trainer's data loading, re-implemented from its rules in docs/facts.md §11 (the source file of
# each rule is named there): the data folder is the --dataset / data_root name, which also switches the
# vertex loading; a wav without its .npy is dropped; subject = the name before the last '_'.
TEST_A, TEST_B = CODETALKER_SUBJECTS, "F1 F5 F6 F7 F8 M1 M2 M6".split()
ALL_BIWI = [f"{g}{i}" for g, n in (("F", 8), ("M", 6)) for i in range(1, n + 1)]
LOADERS = {  # trainer: (templates file, {split: (subjects, sentence ids)})
    "faceformer": ("templates.pkl", {"train": (TEST_A, BIWI_SPLITS["train"]), "val": (TEST_A, BIWI_SPLITS["val"]),
                                     "test-A": (TEST_A, BIWI_SPLITS["test"])}),  # main.py's BIWI subject flags
    "codetalker": ("templates.pkl", {"train": (TEST_A, BIWI_SPLITS["train"]), "val": (TEST_A, BIWI_SPLITS["val"]),
                                     "test-B": (TEST_B, BIWI_SPLITS["test"])}),  # config/BIWI/stage2.yaml
    "faceXhubert": ("templates_scaled.pkl", {split: (ALL_BIWI, ids) for split, ids in FACEXHUBERT.items()}),
}
FRAME_STEP = {"BIWI": 1, "vocaset": 2}  # the switch: np.load(...) as is, or [::2, :]


def load_like(trainer, out, dataset):
    """``trainer``'s read_data on ``out``, run as ``--dataset dataset`` from ``out``'s parent
    folder: {stem: record}, {split: sorted stems}."""
    template_file, splits = LOADERS[trainer]
    root = os.path.join(out, dataset)
    templates = load_restricted(open(os.path.join(root, template_file), "rb").read(), template_file)
    data = {}
    for r, _, files in os.walk(os.path.join(root, "wav")):
        for f in files:
            if not f.endswith("wav"):
                continue
            key = f.replace("wav", "npy")
            vertice_path = os.path.join(root, "vertices_npy", key)
            if not os.path.exists(vertice_path):
                continue
            subject = "_".join(key.split("_")[:-1])
            audio, rate = sf.read(os.path.join(r, f), dtype="float32")  # librosa.load(sr=16000): the whole file
            vertice = np.load(vertice_path, allow_pickle=False)[::FRAME_STEP[dataset]].astype(np.float32)
            record = {"audio": audio, "rate": rate, "template": templates[subject].reshape(-1), "vertice": vertice,
                      "subject": subject, "sentence": int(key.split(".")[0][-2:])}
            if trainer == "faceXhubert":  # Dataset.__getitem__: the id after the '_', > 40 is expressive
                record["emotion"] = int(int(f.split(".")[0].split("_")[1]) > 40)
            data[key[:-4]] = record
    chosen = {split: sorted(k for k, v in data.items() if v["subject"] in subjects and v["sentence"] in ids)
              for split, (subjects, ids) in splits.items()}
    return data, chosen


@pytest.mark.parametrize("trainer", list(LOADERS))
def test_each_trainers_loader_reads_the_export_for_it(prepared, tmp_path, capsys, trainer):
    out = str(tmp_path / "export")
    assert main(["export", prepared, "-o", out, "--for", trainer, "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert sorted(os.listdir(out)) == [".fxh-export", "BIWI"]  # run as --dataset BIWI beside it
    data, chosen = load_like(trainer, out, "BIWI")
    ds = PreparedDataset(prepared)
    preset = "faceXhubert" if trainer == "faceXhubert" else "codetalker"

    def key_of(stem):  # the export's name → fxh's key (F2_e01 → F2_41)
        return stem if trainer == "faceXhubert" else f"{stem.split('_e')[0]}_{int(stem[-2:]) + 40}"

    assert {split: sorted(map(key_of, stems)) for split, stems in chosen.items()} == {
        split: sorted(ds.split(split, preset)) for split in chosen}
    longer = 0
    for stem, v in data.items():
        s = ds[key_of(stem)]
        np.testing.assert_array_equal(v["audio"], s.audio_full)  # the whole recording
        np.testing.assert_array_equal(v["vertice"], np.asarray(s.vertices).reshape(len(s.vertices), -1))
        np.testing.assert_array_equal(v["template"], s.template.reshape(-1))
        assert v["rate"] == 16000 and v.get("emotion", s.emotion) == s.emotion
        longer += len(v["audio"]) > len(s.audio)
    assert longer > 0  # the synthetic corpus has recordings that run past their scan
    if trainer == "faceXhubert":
        assert len(data) == len(ds.keys()) and "left out" not in printed
    else:
        assert len(data) == 10 and printed.endswith("; 9 neutral sequences left out (codetalker names)\n")


def test_aligned_audio_is_the_frames_span(prepared, tmp_path, capsys):
    out = str(tmp_path / "ff")
    assert main(["export", prepared, "-o", out, "--audio", "aligned", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["audio"] == "aligned"
    ds = PreparedDataset(prepared)
    for key in ds.keys():
        audio, _ = sf.read(os.path.join(out, "wav", f"{key}.wav"), dtype="float32")
        np.testing.assert_array_equal(audio, ds[key].audio)
        assert len(audio) == len(ds[key].vertices) * 640


def test_the_vocaset_trainers_layout_sits_in_vocaset_at_60_fps(tmp_path, capsys):
    from kit import write_vocaset

    subject = "FaceTalk_170728_03272_TA"
    write_vocaset(str(tmp_path / "VOCASET"), {(subject, "sentence01"): (40, 0.7), (subject, "sentence02"): (31, 0.55)})
    at60, at30 = str(tmp_path / "ds60"), str(tmp_path / "ds30")
    for out, fps in ((at60, "60"), (at30, "30")):
        assert main(["prepare", "--from", "vocaset", str(tmp_path / "VOCASET"), "--fps", fps, "-o", out,
                     "--quiet"]) == 0
    out = str(tmp_path / "export")
    assert main(["export", at60, "-o", out, "--for", "faceformer", "--quiet"]) == 0
    assert os.path.isfile(os.path.join(out, "vocaset", "templates", "FLAME_sample.ply"))
    data, chosen = load_like("faceformer", out, "vocaset")
    ds = PreparedDataset(at60)
    assert sorted(data) == [f"{subject}_sentence01", f"{subject}_sentence02"]
    for stem, v in data.items():  # the loader's [::2] makes the 30 fps frames of the 60 fps export
        s = ds[f"{subject}_{stem[-2:]}"]
        np.testing.assert_array_equal(v["vertice"], np.asarray(s.vertices)[::2].reshape(-1, 5023 * 3))
        np.testing.assert_array_equal(v["audio"], s.audio_full)
    capsys.readouterr()
    assert main(["export", at30, "-o", str(tmp_path / "e30"), "--for", "codetalker", "--quiet"]) == 2
    assert capsys.readouterr().err == (
        f"fxh-data export: error: {at30}: 30 fps, but codetalker's VOCASET loader keeps every 2nd frame of what it "
        "reads, expecting 60 fps: prepare with --fps 60\n")
    assert not os.path.exists(tmp_path / "e30")
    assert main(["export", at60, "-o", str(tmp_path / "ex"), "--for", "faceXhubert", "--quiet"]) == 2
    assert capsys.readouterr().err == (
        f"fxh-data export: error: {at60}: faceXhubert's data loader reads only biwi data (folder BIWI/), and this "
        "dataset is neither (5023 vertices, split preset vocaset); export without --for\n")


def test_a_faceXhubert_folder_with_templates_scaled_imports(prepared, tmp_path):
    out = tmp_path / "export"
    assert main(["export", prepared, "-o", str(out), "--for", "faceXhubert", "--quiet"]) == 0
    again = str(tmp_path / "again")
    assert main(["prepare", "--from", "faceformer", str(out / "BIWI"), "-o", again, "--quiet"]) == 0
    src, imp = PreparedDataset(prepared), PreparedDataset(again)
    assert imp.keys() == src.keys()
    for k in src.keys():
        np.testing.assert_array_equal(imp[k].audio_full, src[k].audio_full)


def test_for_and_another_naming_is_one_line(prepared, tmp_path, capsys):
    assert main(["export", prepared, "-o", str(tmp_path / "x"), "--for", "faceformer", "--naming", "faceXhubert"]) == 2
    assert capsys.readouterr().err == ("fxh-data export: error: --for faceformer names the files as codetalker does; "
                                       "leave out --naming faceXhubert\n")


@pytest.mark.parametrize("subtype,bits", [("PCM_16", 16), ("PCM_24", 24)])
def test_pcm_wavs_read_with_the_standard_wave_module_within_half_a_step(prepared, tmp_path, capsys, subtype, bits):
    import wave

    out = tmp_path / "ff"
    assert main(["export", prepared, "-o", str(out), "--wav-subtype", subtype, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["clipped_samples"] == 0
    ds = PreparedDataset(prepared)
    step = 2.0 ** (1 - bits)  # full scale ±1 in 2^bits steps
    worst = 0.0
    for key in ds.keys():
        s = ds[key]
        audio = np.asarray(s.audio_full, np.float64)  # the export writes the whole recording (FACTS §9)
        assert np.abs(audio).max() < 1 - step  # nothing to clip in this corpus
        path = str(out / "wav" / f"{s.subject}_{s.sentence:02d}.wav")
        with wave.open(path) as w:
            assert (w.getnchannels(), w.getsampwidth(), w.getframerate()) == (1, bits // 8, 16000)
            pcm = np.frombuffer(w.readframes(w.getnframes()), np.uint8).reshape(-1, bits // 8)
        # little-endian two's complement, assembled by hand
        ints = sum(pcm[:, i].astype(np.int64) << (8 * i) for i in range(bits // 8))
        ints = np.where(ints >= 2 ** (bits - 1), ints - 2 ** bits, ints)
        assert len(ints) == len(audio)
        worst = max(worst, np.abs(ints * step - audio).max())
        decoded, rate = sf.read(path, dtype="float64")
        assert rate == 16000
        np.testing.assert_array_equal(decoded, ints * step)  # soundfile reads the same values
    assert step / 4 < worst <= step / 2 * (1 + 1e-9)  # rounded to the nearest step, not truncated or rescaled


def test_pcm_clips_at_full_scale_and_counts_it():
    from fxh_data.exports.trainers import wav_bytes

    data, clipped = wav_bytes(np.array([1.5, -1.5, 1.0, -1.0, 0.5, -0.25]), 16000, "PCM_16")
    assert clipped == 3  # +1.0 is one step beyond 16-bit PCM's largest value, 32767/32768
    np.testing.assert_array_equal(sf.read(io.BytesIO(data), dtype="int16")[0],
                                  [32767, -32768, 32767, -32768, 16384, -8192])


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
    skipped = {r.key: r.reason for r in imp.manifest.skipped}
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
    from fxh_data.dataset.validate import validate

    return validate(folder).ok


BIWI_TO_GLTF = np.diag([1.0, -1.0, -1.0]) / 1000  # mm in camera axes (y down) → glTF's metres, +Y up, front +Z


def glb_parts(path):
    """The JSON document and the binary chunk of a .glb, by the container's spec."""
    import struct

    glb = open(path, "rb").read()
    magic, version, length = struct.unpack("<III", glb[:12])
    assert magic == 0x46546C67 and version == 2 and length == len(glb)
    jlen = struct.unpack("<I", glb[12:16])[0]
    return json.loads(glb[20:20 + jlen]), glb[20 + jlen + 8:]


def glb_attribute(doc, binary, name, width):
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"][name]]
    view = doc["bufferViews"][acc["bufferView"]]
    return np.frombuffer(binary, "<f4", acc["count"] * width, view["byteOffset"]).reshape(-1, width), acc


@pytest.mark.parametrize("half", [True, False])
def test_vertex_animation_texture_round_trips(prepared, tmp_path, half):
    import OpenEXR

    from fxh_data.exports.vat import read_vat

    ds = PreparedDataset(prepared)
    key = ds.keys()[1]
    s = ds[key]
    raw = ds.to_raw(s.subject, s.vertices)
    rest = ds.template(s.subject, raw=True)
    out = tmp_path / "vat.exr"
    args = ["export", prepared, "--format", "exr", "--key", key, "-o", str(out)] + ([] if half else ["--float32"])
    assert main(args) == 0
    offsets, header = read_vat(str(out))
    expected = ((raw - rest) @ BIWI_TO_GLTF.T).astype(np.float32)  # metres, glTF's axes, like the glb
    if half:  # half precision: 11 significant bits
        np.testing.assert_allclose(offsets, expected, rtol=2 ** -11, atol=2 ** -24 * 4)
    else:
        np.testing.assert_allclose(offsets, expected, rtol=2 ** -23, atol=2 ** -40)
    with OpenEXR.File(str(out)) as f:
        h = f.header()
        pix = f.channels()["RGB"].pixels
        assert h["compression"] == OpenEXR.ZIP_COMPRESSION
        assert pix.dtype == (np.float16 if half else np.float32)
    # 23370 vertices wrap at 8192: 3 rows a frame
    assert pix.shape == (3 * len(raw), 8192, 3) and header["fxhRowsPerFrame"] == 3
    meta = json.load(open(tmp_path / "vat.json"))
    assert meta["units"] == header["fxhUnits"] == "m"
    np.testing.assert_allclose(meta["bounds_min"], expected.min((0, 1)), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(header["fxhBoundsMax"]), expected.max((0, 1)), rtol=1e-6)
    # the companion mesh: the rest positions in the same metres and axes, no node transform
    doc, binary = glb_parts(tmp_path / "vat.glb")
    assert set(doc["nodes"][0]) == {"mesh", "name"}
    positions, acc = glb_attribute(doc, binary, "POSITION", 3)
    np.testing.assert_allclose(positions, rest @ BIWI_TO_GLTF.T, rtol=2 ** -23, atol=2 ** -40)
    np.testing.assert_allclose(acc["min"], (rest @ BIWI_TO_GLTF.T).min(0), rtol=1e-6)
    # its normals: unit, area-weighted (trimesh's face normals weighted by area), so engines shade it smooth
    normals, _ = glb_attribute(doc, binary, "NORMAL", 3)
    mesh = trimesh.Trimesh(positions.astype(np.float64), ds.faces, process=False)
    np.testing.assert_allclose(normals, trimesh.geometry.mean_vertex_normals(
        len(positions), ds.faces, mesh.face_normals * mesh.area_faces[:, None]), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    # frame 0 in the engine: rest + offset = the first frame, in metres
    np.testing.assert_allclose(positions + offsets[0], raw[0] @ BIWI_TO_GLTF.T, rtol=0,
                               atol=2 ** -11 * np.abs(expected).max() + 1e-7)  # 1e-7 m: float32 at 0.7 m
    # TEXCOORD_1 looks each vertex up in frame 0
    uv1, _ = glb_attribute(doc, binary, "TEXCOORD_1", 2)
    v = np.array([0, 8191, 8192, 23369])
    cols = np.floor(uv1[v, 0] * 8192).astype(int)
    rows = np.floor(uv1[v, 1] * pix.shape[0]).astype(int)
    np.testing.assert_array_equal(cols, v % 8192)
    np.testing.assert_array_equal(rows, v // 8192)
    frame = len(raw) - 1  # frame t: add t·R/H to v
    rows_t = np.floor((uv1[v, 1] + frame * 3 / pix.shape[0]) * pix.shape[0]).astype(int)
    np.testing.assert_allclose(pix[rows_t, cols].astype(np.float32), expected[frame, v], rtol=2 ** -10,
                               atol=2 ** -24 * 4)


# Each importer's UV convention, as its documentation states it: where its v = 0 is in the image
# (glTF 2.0 §3.7.2.1: the image's top-left; Unreal: top-left, its glTF import keeps V; Blender and
# Unity: bottom-left, their glTF importers store 1 − v), written here rather than taken from fxh.
UV_ORIGIN = {"gltf": "top", "unreal": "top", "blender": "bottom", "unity": "bottom"}


@pytest.mark.parametrize("importer", list(UV_ORIGIN))
def test_each_importers_vat_lookup_finds_each_vertex_in_each_frame(prepared, tmp_path, importer):
    import OpenEXR

    ds = PreparedDataset(prepared)
    key = ds.keys()[1]
    s = ds[key]
    expected = ((ds.to_raw(s.subject, s.vertices) - ds.template(s.subject, raw=True)) @ BIWI_TO_GLTF.T)
    assert main(["export", prepared, "--format", "exr", "--key", key, "-o", str(tmp_path / "vat.exr"),
                 "--float32"]) == 0
    meta = json.load(open(tmp_path / "vat.json"))
    with OpenEXR.File(str(tmp_path / "vat.exr")) as f:  # OpenEXR's own reader: rows top to bottom, as stored
        pix = np.asarray(f.channels()["RGB"].pixels, np.float32)
    h, w, _ = pix.shape
    doc, binary = glb_parts(tmp_path / "vat.glb")
    uv, _ = glb_attribute(doc, binary, "TEXCOORD_1", 2)
    u, v = uv[:, 0].astype(np.float64), uv[:, 1].astype(np.float64)
    if UV_ORIGIN[importer] == "bottom":
        v = 1 - v  # what that importer stores
    sign = meta["frame_v_sign"][importer]
    assert sign == (1 if UV_ORIGIN[importer] == "top" else -1) and meta["frame_v_step"] == 3 / h
    cols = np.floor(u * w).astype(int)
    for t in (0, 1, len(expected) - 1):
        at = np.floor((v + sign * t * meta["frame_v_step"]) * h).astype(int)
        rows = at if UV_ORIGIN[importer] == "top" else h - 1 - at  # the image row that v falls in
        np.testing.assert_array_equal(pix[rows, cols], expected[t].astype(np.float32))
        if t:  # the other sign falls off the texture (a clamped sampler reads the edge row: another frame)
            wrong = np.floor((v - sign * t * meta["frame_v_step"]) * h).astype(int)
            assert ((wrong < 0) | (wrong >= h)).all()


# where scripts/env.sh installs the validator (npm install --prefix .venv/node)
LOCAL_NODE_MODULES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".venv", "node",
                                  "node_modules")


@pytest.fixture
def gltf_validator():
    """(node, the folder holding the npm package gltf-validator), the Khronos glTF validator: the
    one scripts/env.sh installs, else a global one."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if not (node and npm):
        pytest.skip("node/npm are not installed")
    for root in (LOCAL_NODE_MODULES,
                 subprocess.run([npm, "root", "-g"], capture_output=True, text=True, timeout=60).stdout.strip()):
        if os.path.isfile(os.path.join(root, "gltf-validator", "package.json")):
            return node, root
    pytest.skip("the glTF validator is not installed (scripts/env.sh test installs it into .venv/node)")


VALIDATE_JS = ("require('gltf-validator').validateBytes(new Uint8Array(require('fs').readFileSync(process.argv[1])))"
               ".then(r => console.log(JSON.stringify(r)))")


def validated(gltf_validator, path):
    """The validator's report on the glb at ``path``, asserting it found no error and no warning."""
    node, root = gltf_validator
    r = subprocess.run([node, "-e", VALIDATE_JS, str(path)], capture_output=True, text=True,
                       env={**os.environ, "NODE_PATH": root}, timeout=120)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    issues = report["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    return report


def test_vat_mesh_passes_the_khronos_gltf_validator(prepared, tmp_path, gltf_validator):
    assert main(["export", prepared, "--format", "exr", "--key", "F1_41", "-o", str(tmp_path / "vat.exr")]) == 0
    report = validated(gltf_validator, tmp_path / "vat.glb")
    assert report["info"]["totalVertexCount"] == 23370 and report["info"]["totalTriangleCount"] == 46068


def test_the_morph_target_animation_passes_the_khronos_gltf_validator(prepared, tmp_path, gltf_validator):
    assert main(["export", prepared, "--format", "glb", "--key", "F1_41", "-o", str(tmp_path / "m.glb")]) == 0
    report = validated(gltf_validator, tmp_path / "m.glb")
    assert report["info"]["totalVertexCount"] == 23370 and report["info"]["animationCount"] == 1
    assert report["info"]["maxAttributes"] == 2  # POSITION and NORMAL
    from fxh_data.exports.gltf import channels, morph_glb_bytes

    grid = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0)), -1).reshape(-1, 2) * 0.01
    neutral = np.column_stack([grid, np.zeros(12)])  # a synthetic rig of three channels on a 4 × 3 sheet
    faces = np.array([[r * 4 + c, r * 4 + c + 1, (r + 1) * 4 + c + 1] for r in range(2) for c in range(3)]
                     + [[r * 4 + c, (r + 1) * 4 + c + 1, (r + 1) * 4 + c] for r in range(2) for c in range(3)])
    rng = np.random.default_rng(0)
    (tmp_path / "rig.glb").write_bytes(morph_glb_bytes(channels(
        neutral, rng.normal(0, 0.002, (3, 12, 3)), rng.random((5, 3)), ("jawOpen", "eyeBlinkLeft", "mouthClose")),
        faces, 60.0))
    assert validated(gltf_validator, tmp_path / "rig.glb")["info"]["animationCount"] == 1


def test_a_synthetic_dataset_stays_labelled_synthetic_through_the_trainers_layout(tmp_path):
    """export writes fxh-synthetic.json beside the layout, and prepare --from faceformer reads the
    label back: a synthetic corpus never becomes real data by a round trip."""
    corpus, first, exported, again = (str(tmp_path / n) for n in ("corpus", "first", "ff", "again"))
    assert main(["synth", corpus, "--subjects", "1", "--sentences", "1,41", "--seconds", "0.4", "--quiet"]) == 0
    assert main(["prepare", *sorted(glob.glob(os.path.join(corpus, "*.tgz"))), "-o", first, "--quiet"]) == 0
    assert main(["export", first, "-o", exported, "--quiet"]) == 0
    assert json.load(open(os.path.join(exported, "fxh-synthetic.json")))["synthetic"] is True
    assert main(["prepare", "--from", "faceformer", exported, "-o", again, "--quiet"]) == 0
    assert PreparedDataset(first).manifest.synthetic and PreparedDataset(again).manifest.synthetic


# --- one rule for a single file's folder: made where missing, refused up front where a file is ------
@pytest.mark.parametrize("fmt, companions", [("pc2", ("obj",)), ("mdd", ("obj",)), ("exr", ("json", "glb"))])
def test_a_single_file_output_makes_its_missing_folders(prepared, tmp_path, fmt, companions):
    out = tmp_path / "new" / "sub" / f"x.{fmt}"
    assert main(["export", prepared, "--format", fmt, "--key", "F1_41", "-o", str(out)]) == 0
    assert sorted(os.listdir(out.parent)) == sorted([f"x.{fmt}"] + [f"x.{c}" for c in companions])


@pytest.mark.parametrize("fmt", ["pc2", "mdd", "exr"])
def test_a_single_file_output_under_a_file_is_refused_in_one_line_and_nothing_made(prepared, tmp_path, capsys, fmt):
    (tmp_path / "plain").write_bytes(b"someone's file")
    out = tmp_path / "plain" / "sub" / f"x.{fmt}"
    assert main(["export", prepared, "--format", fmt, "--key", "F1_41", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"fxh-data export: error: {out}: {tmp_path / 'plain'} is a file, not a folder; choose another -o"
    assert sorted(os.listdir(tmp_path)) == ["plain"] and (tmp_path / "plain").read_bytes() == b"someone's file"


def test_a_single_file_output_under_a_fifo_is_refused_without_opening_it(prepared, tmp_path, capsys):
    os.mkfifo(tmp_path / "pipe")
    out = tmp_path / "pipe" / "x.pc2"
    assert main(["export", prepared, "--format", "pc2", "--key", "F1_41", "-o", str(out)]) == 2
    assert capsys.readouterr().err.strip().endswith(f"{tmp_path / 'pipe'} is a fifo, not a folder; choose another -o")
