"""Issue 19 item 1: one frame-numbering rule for every reader. Any consecutive run of frame
numbers is a sequence (0-, 1- or N-based), the manifest records where it starts, a gap is
reported by its numbers."""

from __future__ import annotations

import csv
import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from kit import (
    frames_around,
    noise_audio,
    obj_bytes,
    ply_ascii,
    small_face,
    tar_bytes,
    vl_bytes,
    wav_bytes,
    write_tgz,
    write_vocaset,
)

from fxh_data.corpora.numbering import frame_run
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.validate import validate
from fxh_data.errors import InputError
from fxh_data.io.archive import MAX_FOLDER_DEPTH
from fxh_data.prepare.align import CAPTURE_RATES, rate_hint
from fxh_data.prepare.pipeline import PrepareOptions, prepare

OPTS = dict(progress=False)
FPS = 25


def _write(path: str, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def _normalised(v: np.ndarray, template: np.ndarray) -> np.ndarray:
    """FaceXHuBERT's per-axis recipe: (v − mean(T)) / (max(T) − min(T))."""
    return (v.astype(np.float64) - template.mean(0)) / (template.max(0) - template.min(0))


# (sequence name, frame file names in the order written (not number order), numbers kept)
BLENDER = [f"head_{n:06d}.obj" for n in (3, 0, 5, 1, 4, 2, 6)]  # Blender/Maya: name_000000.obj on
CAPTURE = [f"{n:06d}.obj" for n in range(141, 101, -1)]  # Multiface/meshtalk: 000102.obj … 000141.obj
ONE_GAP = [f"{n:06d}.obj" for n in range(102, 142) if n != 117]
GAPS = [f"{n:06d}.obj" for n in range(102, 142) if n not in (117, 120, 121, 122)]
ROWS = {"blender": BLENDER, "capture": CAPTURE, "one_gap": ONE_GAP, "gaps": GAPS}


def _number(name: str) -> int:
    return int(name.rsplit("_", 1)[-1].split(".")[0])


def build_table(root: str) -> dict:
    """A table whose rows are frame folders numbered as their sources write them; returns
    {sequence: (frames in number order (T, V, 3) float32, template)}."""
    template, faces = small_face(seed=7, n=24)
    _write(f"{root}/S1/template.obj", obj_bytes(template, faces))
    rows, expected = [], {}
    for i, (seq, names) in enumerate(ROWS.items()):
        numbers = sorted(_number(n) for n in names)
        frames = frames_around(template, len(numbers), seed=i)
        by_number = dict(zip(numbers, frames, strict=True))
        for name in names:  # written out of number order: the reader must sort by number
            _write(f"{root}/S1/{seq}/{name}", obj_bytes(by_number[_number(name)], faces))
        pcm = (noise_audio(len(numbers) / FPS, 16000, seed=i) * 20000).astype(np.int16)
        _write(f"{root}/audio/{seq}.wav", wav_bytes(pcm, 16000))
        rows.append({"subject": "S1", "sequence": seq, "frames": f"S1/{seq}", "audio": f"audio/{seq}.wav",
                     "template": "S1/template.obj", "fps": FPS})
        expected[seq] = (np.stack([by_number[n] for n in numbers]), template)
    with open(f"{root}/LIST.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return expected


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("numbered"))
    expected = build_table(root)
    out = str(tmp_path_factory.mktemp("prepared") / "ds")
    prepare([f"{root}/LIST.csv"], out, PrepareOptions(corpus="table", **OPTS))
    return expected, out


def test_a_blender_and_a_capture_numbered_folder_are_prepared_in_number_order(table):
    expected, out = table
    ds = PreparedDataset(out)
    assert [s.key for s in ds.manifest.samples] == ["S1_S_blender", "S1_S_capture"]
    for seq, first in (("blender", 0), ("capture", 102)):
        s = ds[f"S1_S_{seq}"]
        frames, template = expected[seq]
        assert s.vertices.shape == frames.shape
        np.testing.assert_allclose(s.vertices, _normalised(frames, template), rtol=0, atol=2e-7)
        assert s.meta.first_frame == first and s.meta.frames == len(frames)
    assert validate(out).errors == []  # the manifest with its first frames passes its schema


def test_gaps_are_reported_by_their_numbers(table):
    _, out = table
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert {s["key"]: (s["reason"], s["message"], s["source"]) for s in m["skipped"]} == {
        "S1_S_one_gap": ("unreadable", "frames 102–141: 117 missing", "LIST.csv:4: frames S1/one_gap"),
        "S1_S_gaps": ("unreadable", "frames 102–141: 117, 120–122 missing", "LIST.csv:5: frames S1/gaps"),
    }


def test_a_zero_based_mesh_sequence_folder_is_read_from_frame_0(tmp_path):
    template, faces = small_face(n=20)
    root = tmp_path / "mesh"
    _write(f"{root}/templates/S1.ply", ply_ascii(template, faces))
    frames = frames_around(template, 8)
    for n in (5, 0, 7, 2, 1, 6, 3, 4):
        _write(f"{root}/S1/01/face_{n:06d}.ply", ply_ascii(frames[n], faces))
    _write(f"{root}/audio/S1_01.wav", wav_bytes(noise_audio(8 / FPS, 16000), 16000))
    out = str(tmp_path / "ds")
    prepare([str(root)], out, PrepareOptions(corpus="meshseq", **OPTS))
    ds = PreparedDataset(out)
    assert ds.manifest.skipped == () and ds.manifest.samples[0].first_frame == 0
    np.testing.assert_allclose(ds["S1_01"].vertices, _normalised(frames, template), rtol=0, atol=2e-7)


def test_vocaset_follows_the_same_rule(tmp_path):
    voca = str(tmp_path / "voca")
    arrays = write_vocaset(voca, {("FaceTalk_170728_03272_TA", "sentence01"): (24, 0.41)},
                           extra_index={"FaceTalk_170728_03272_TA": {"sentence02": {0: 0, 1: 1, 3: 2, 4: 3, 9: 4}}})
    out = str(tmp_path / "ds")
    m = prepare([voca], out, PrepareOptions(corpus="vocaset", **OPTS)).manifest
    assert [s.first_frame for s in m.samples] == [1]
    assert [(s.key, s.reason, s.message) for s in m.skipped] == [
        ("FaceTalk_170728_03272_TA_02", "unreadable", "frames 0–9: 2, 5–8 missing")]
    assert len(arrays["index"]["FaceTalk_170728_03272_TA"]["sentence01"]) == 24


def test_the_rule_and_its_bounded_message():
    assert frame_run({0: "a", 1: "b", 2: "c"}, "x") == 0
    assert frame_run([102, 104, 103], "x") == 102
    assert frame_run([7], "x") == 7
    with pytest.raises(InputError) as e:
        frame_run(range(0, 2000, 2), "seq")  # 999 gaps: five named, the rest counted
    assert (e.value.source, e.value.message, e.value.reason) == (
        "seq", "frames 0–1998: 1, 3, 5, 7, 9 and 994 more gaps missing", "unreadable")
    with pytest.raises(InputError) as e:
        frame_run([1, 20_000_000], "seq")  # no range is built
    assert e.value.message == "frames 1–20000000: 2–19999999 missing"
    with pytest.raises(InputError) as e:
        frame_run([-1, 0], "seq")
    assert e.value.message == "frame number -1 is not from 0 to 999999999"
    with pytest.raises(InputError) as e:
        frame_run([], "seq")
    assert e.value.message == "no frames in the sequence"


# --- item 8: no recursion on the input's depth ------------------------------------------------
DEEP = 5000  # folders nested below 'deep/': past the recursion limit and, as one path, PATH_MAX (4096)


def _nest(top: str, depth: int) -> None:
    """``depth`` folders 'd' nested in ``top``, a mesh file at the bottom: made one level at a
    time relative to an open folder (dir_fd), since the whole path is longer than PATH_MAX."""
    fd = os.open(top, os.O_RDONLY | os.O_DIRECTORY)
    for _ in range(depth):
        os.mkdir("d", dir_fd=fd)
        below = os.open("d", os.O_RDONLY | os.O_DIRECTORY, dir_fd=fd)
        os.close(fd)
        fd = below
    out = os.open("f1.obj", os.O_WRONLY | os.O_CREAT, dir_fd=fd)
    os.write(out, b"v 0 0 0\n")
    os.close(out)
    os.close(fd)


def _unnest(top: str, depth: int) -> None:
    """Remove what ``_nest`` made, bottom up, one level at a time (shutil.rmtree recurses)."""
    fd = os.open(top, os.O_RDONLY | os.O_DIRECTORY)
    for _ in range(depth):
        below = os.open("d", os.O_RDONLY | os.O_DIRECTORY, dir_fd=fd)
        os.close(fd)
        fd = below
    os.unlink("f1.obj", dir_fd=fd)
    for _ in range(depth):
        up = os.open("..", os.O_RDONLY | os.O_DIRECTORY, dir_fd=fd)
        os.close(fd)
        fd = up
        os.rmdir("d", dir_fd=fd)
    os.close(fd)


def test_a_folder_nested_5000_deep_is_one_line_and_the_rest_is_prepared(tmp_path):
    template, faces = small_face(n=20)
    root = tmp_path / "mesh"
    _write(f"{root}/templates/S1.ply", ply_ascii(template, faces))
    for n, frame in enumerate(frames_around(template, 8), 1):
        _write(f"{root}/S1/01/face_{n}.ply", ply_ascii(frame, faces))
    _write(f"{root}/audio/S1_01.wav", wav_bytes(noise_audio(8 / FPS, 16000), 16000))
    os.makedirs(root / "deep")
    _nest(str(root / "deep"), DEEP)
    try:
        out = tmp_path / "ds"
        p = subprocess.run([sys.executable, "-m", "fxh_cli.data", "prepare", "--from", "meshseq", str(root),
                            "-o", str(out)], capture_output=True, text=True, timeout=120)
    finally:
        _unnest(str(root / "deep"), DEEP)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr[-2000:]
    m = json.load(open(out / "manifest.json"))
    assert [s["key"] for s in m["samples"]] == ["S1_01"]
    skipped = "mesh/deep/" + "/".join(["d"] * MAX_FOLDER_DEPTH)  # 65 levels below the source, and all below it
    assert [(r["source"], r["reason"], r["message"]) for r in m["rejected"]] == [
        (skipped, "unsafe_member", "folder more than 64 levels deep (it and all below it), not read")]
    printed = p.stdout + p.stderr
    assert sum("levels deep" in line for line in printed.splitlines()) == 1, printed


def test_an_archive_with_a_member_nested_5000_deep_is_read_whole(tmp_path):
    template, faces = small_face()
    frames = frames_around(template, 8)
    deep = "/".join(["d"] * DEEP) + "/notes.txt"  # a PAX long name of 10,009 characters
    seq = tar_bytes({f"frame_{n:03d}.vl": vl_bytes(f) for n, f in enumerate(frames, 1)} | {f"01/{deep}": b"x"})
    write_tgz(str(tmp_path / "faces01.tgz"), {"faces/F1.obj": obj_bytes(template, faces), "faces/F1/01.tar": seq,
                                              deep: b"x", "audio/F1_01_cut.wav": wav_bytes(noise_audio(8 / FPS, 16000),
                                                                                           16000)})
    m = prepare([str(tmp_path / "faces01.tgz")], str(tmp_path / "ds"), PrepareOptions(**OPTS)).manifest
    assert [s.key for s in m.samples] == ["F1_01"] and m.samples[0].first_frame == 1
    assert m.rejected == () and [(r.count, list(r.examples)) for r in m.ignored] == [
        (1, [f"faces01.tgz:{deep}"])]


# --- item 6: a hint where the audio/scan ratio matches a known rate -------------------------------
def test_vocaset_named_trainers_layout_without_source_fps_hints_at_60_fps(tmp_path):
    """FaceFormer's VOCASET arrays are 60 fps; read as the layout's default 25 fps, 90 frames last
    3.6 s beside 1.5 s of audio: the skip names the rate that fits."""
    template, faces = small_face(seed=3, n=24)
    root = tmp_path / "ff"
    name = "FaceTalk_170728_03272_TA_sentence01"
    os.makedirs(root / "vertices_npy")
    np.save(root / "vertices_npy" / f"{name}.npy", frames_around(template, 90).reshape(90, -1))
    _write(f"{root}/wav/{name}.wav", wav_bytes(noise_audio(1.5, 16000), 16000))
    with open(root / "templates.pkl", "wb") as f:
        pickle.dump({"FaceTalk_170728_03272_TA": template}, f, protocol=2)
    _write(f"{root}/templates/topology.ply", ply_ascii(template, faces))
    m = prepare([str(root)], str(tmp_path / "ds"), PrepareOptions(corpus="faceformer", **OPTS)).manifest
    assert [(s.key, s.reason, s.message) for s in m.skipped] == [
        ("FaceTalk_170728_03272_TA_01", "misaligned", "audio 1.500 s vs scan 3.600 s (mismatch -2.100 s > 0.2 s) "
         "(the ratio 2.40 is 60 fps read as 25: --source-fps 60?)")]
    m = prepare([str(root)], str(tmp_path / "ds60"), PrepareOptions(corpus="faceformer", source_fps=60,
                                                                     **OPTS)).manifest
    assert m.skipped == () and [(s.key, s.frames) for s in m.samples] == [
        ("FaceTalk_170728_03272_TA_01", 90)]


def test_no_hint_where_no_known_rate_fits():
    assert rate_hint(90, 24000, 25, 0.2, CAPTURE_RATES) == " (the ratio 2.40 is 60 fps read as 25: --source-fps 60?)"
    assert rate_hint(90, 48000, 25, 0.2, CAPTURE_RATES) == " (the ratio 1.20 is 30 fps read as 25: --source-fps 30?)"
    assert rate_hint(90, 40000, 25, 0.2, CAPTURE_RATES) == ""  # 36 fps: no known rate within 0.2 s
    assert rate_hint(90, 0, 25, 0.2, CAPTURE_RATES) == ""
