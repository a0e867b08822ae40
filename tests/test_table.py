"""The table-driven corpus: a MEAD-style table (2 subjects, 3 emotions × 2 intensities, tiny
meshes in every frames format) → prepare → validate → fxh-train (tiny) → fxh-predict --emotion
--intensity; bad rows reported by line, the rest prepared."""

import csv
import hashlib
import json
import os

import numpy as np
import pytest
from kit import frames_around, mdd_by_hand, noise_audio, obj_bytes, pc2_by_hand, ply_ascii, small_face, wav_bytes

from fxh_cli.data import main as data_main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.summary import summarise
from fxh_data.errors import InputError
from fxh_data.io.pointcache import read_point_cache

SUBJECTS = ("M003", "W009")
EMOTIONS = ("angry", "happy", "neutral")
INTENSITIES = (1, 2)
FPS = 25
VERTICES = 30
# frames formats, one per (emotion, intensity): a folder of OBJ, of PLY, .npy (T, V, 3), .npz (T, 3V), .pc2, .mdd
FORMATS = ("obj", "ply", "npy", "npz", "pc2", "mdd")
SPLIT = {("neutral", 2): "val", ("happy", 2): "test"}  # the rest train


def _frames_count(i: int) -> int:
    return 6 + i  # 6…11 frames: every sequence its own length


def _write(path: str, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def build_mead(root: str) -> dict:
    """The corpus and its table; returns {(subject, sequence): (frames float32, audio int16, template float64)}
    and the table's path under 'table'."""
    rows, expected = [], {}
    for s_index, subject in enumerate(SUBJECTS):
        template, faces = small_face(seed=10 + s_index, n=VERTICES)
        _write(f"{root}/{subject}/template.obj", obj_bytes(template, faces))
        i = 0
        for emotion in EMOTIONS:
            for intensity in INTENSITIES:
                seq = f"{emotion}_{intensity}_001"
                t = _frames_count(i)
                frames = frames_around(template, t, seed=100 * s_index + i)
                fmt = FORMATS[i]
                base = f"{subject}/{seq}"
                if fmt in ("obj", "ply"):
                    for n in range(t):  # numbered from 1, names that sort wrongly as text
                        mesh = obj_bytes(frames[n], faces) if fmt == "obj" else ply_ascii(frames[n], faces)
                        _write(f"{root}/{base}/f{n + 1}.{fmt}", mesh)
                    _write(f"{root}/{base}/notes.txt", b"not a frame")
                    frames_cell = base
                elif fmt == "npy":
                    frames_cell = f"{base}.npy"
                    os.makedirs(os.path.dirname(f"{root}/{frames_cell}"), exist_ok=True)
                    np.save(f"{root}/{frames_cell}", frames)
                elif fmt == "npz":
                    frames_cell = f"{base}.npz"
                    np.savez(f"{root}/{frames_cell}", verts=frames.reshape(t, -1))
                elif fmt == "pc2":
                    frames_cell = f"{base}.pc2"
                    _write(f"{root}/{frames_cell}", pc2_by_hand(frames))
                else:
                    frames_cell = f"{base}.mdd"
                    _write(f"{root}/{frames_cell}", mdd_by_hand(frames, FPS))
                pcm = (noise_audio(t / FPS, 16000, seed=s_index * 10 + i) * 20000).astype(np.int16)
                _write(f"{root}/audio/{subject}_{seq}.wav", wav_bytes(pcm, 16000))
                rows.append({"subject": subject, "sequence": seq, "frames": frames_cell,
                             "audio": f"audio/{subject}_{seq}.wav", "template": f"{subject}/template.obj", "fps": FPS,
                             "emotion": emotion, "intensity": intensity, "sentence": 1 if emotion == "neutral" else "",
                             "split": SPLIT.get((emotion, intensity), "train")})
                expected[subject, seq] = (frames, pcm, template)
                i += 1
    good = rows[0]
    bad = [
        {**good, "sequence": "no_audio", "audio": "audio/missing.wav"},       # skipped: missing_audio
        {**good, "sequence": "bad.name"},                                     # rejected: no usable name
        {**good, "intensity": "high", "sequence": "strong"},                  # skipped: unreadable intensity
        {**good, "sequence": "at_30", "fps": 30},                             # skipped: frame_rate
        {**good, "sequence": "cut_cache", "frames": "cut.pc2"},               # skipped: unreadable point cache
        dict(good),                                                           # rejected: duplicate row
    ]
    _write(f"{root}/cut.pc2", pc2_by_hand(expected[SUBJECTS[0], good["sequence"]][0])[:-7])
    table = f"{root}/LIST.csv"
    with open(table, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(good))
        w.writeheader()
        w.writerows(rows + bad)
    return {"table": table, "expected": expected}


def _tree(root: str) -> dict:
    return {os.path.relpath(os.path.join(d, n), root): hashlib.sha256(open(os.path.join(d, n), "rb").read()).hexdigest()
            for d, _, names in os.walk(root) for n in names}


@pytest.fixture(scope="module")
def mead(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("mead"))
    built = build_mead(root)
    before = _tree(root)
    out = str(tmp_path_factory.mktemp("prepared") / "ds")
    code = data_main(["prepare", "--from", "table", built["table"], "-o", out, "--quiet", "--json"])
    assert code == 0
    assert _tree(root) == before  # inputs are never modified
    return root, built, out


def _normalised(v: np.ndarray, template: np.ndarray) -> np.ndarray:
    """FaceXHuBERT's per-axis recipe, computed here: (v − mean(T)) / (max(T) − min(T))."""
    return (v.astype(np.float64) - template.mean(0)) / (template.max(0) - template.min(0))


def test_every_row_is_prepared_or_reported_with_its_line(mead):
    _, built, out = mead
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert m["schema_version"] == 3 and m["corpus"] == "table"
    assert m["counts"] == {"input_sequences": 16, "written": 12, "skipped": 4}
    skipped = {s["key"]: (s["reason"], s["source"].split(":")[1].split(" ")[0]) for s in m["skipped"]}
    assert skipped == {"M003_S_no_audio": ("missing_audio", "14"), "M003_S_strong": ("unreadable", "16"),
                       "M003_S_at_30": ("frame_rate", "17"), "M003_S_cut_cache": ("unreadable", "18")}
    rejected = {(r["source"], r["reason"]) for r in m["rejected"]}
    assert rejected == {("LIST.csv:15", "unknown_name"), ("LIST.csv:19", "duplicate")}
    # the other files of the frames folders are counted, not lost: 4 folders, 2 of them read again by bad rows
    assert sum(r["count"] for r in m["ignored"]) == 6
    assert m["emotions"] == list(EMOTIONS) and m["intensities"] == list(INTENSITIES)
    assert m["default_split"] == "given"
    assert m["splits"]["given"]["val"] == ["M003_S_neutral_2_001", "W009_S_neutral_2_001"]
    assert m["splits"]["given"]["test"] == ["M003_S_happy_2_001", "W009_S_happy_2_001"]
    assert len(m["splits"]["given"]["train"]) == 8
    provenance = {i["path"] for i in m["provenance"]["inputs"]}
    assert "LIST.csv" in provenance and "LIST.csv:3: frames M003/angry_2_001/f7.ply" in provenance


def test_samples_hold_the_frames_audio_and_identity_of_their_row(mead):
    _, built, out = mead
    ds = PreparedDataset(out)
    assert len(ds) == 12
    for (subject, seq), (frames, pcm, template) in built["expected"].items():
        s = ds[f"{subject}_S_{seq}"]
        emotion, intensity, _ = seq.split("_")
        assert ds.emotions[s.emotion] == emotion and s.intensity == int(intensity)
        assert s.sentence == (1 if emotion == "neutral" else None) and s.meta.sequence == seq
        np.testing.assert_allclose(s.vertices, _normalised(frames, template), rtol=0, atol=2e-7)
        assert np.array_equal(s.audio, pcm.astype(np.float32) / 32768)
    meta_keys = set(ds[0].meta.to_json())
    assert {"intensity", "emotion", "sentence", "sequence"} <= meta_keys
    summary = summarise(ds.manifest)  # what inspect prints: samples per label and intensity
    rows = [seq.split("_")[:2] for _, seq in built["expected"]]
    assert summary["emotions"] == {label: sum(e == label for e, _ in rows) for label in ds.emotions}
    assert summary["intensities"] == {i: sum(n == i for _, n in rows) for i in sorted({n for _, n in rows})}


def test_the_dataset_validates_and_a_second_run_is_byte_identical(mead, tmp_path, capsys):
    root, built, out = mead
    assert data_main(["validate", out, "--quiet"]) == 0
    again = str(tmp_path / "again")
    assert data_main(["prepare", "--from", "table", built["table"], "-o", again, "--jobs", "2", "--quiet",
                      "--json"]) == 0
    shards = sorted(n for n in os.listdir(out) if n.startswith("shard-"))
    assert shards and all(open(os.path.join(out, n), "rb").read() == open(os.path.join(again, n), "rb").read()
                          for n in shards)
    capsys.readouterr()
    assert data_main(["prepare", "--from", "table", built["table"], "-o", again, "--quiet", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["up_to_date"] is True


def test_a_table_without_its_columns_is_one_line(tmp_path, capsys):
    table = tmp_path / "LIST.csv"
    table.write_text("subject,sequence,frames,audio,fps,emotoin\n")
    assert data_main(["prepare", "--from", "table", str(table), "-o", str(tmp_path / "o"), "--quiet"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "LIST.csv: missing column template; unknown column 'emotoin'" in err[0], err


def test_point_caches_read_back_what_was_written(tmp_path):
    frames = frames_around(small_face(3, 12)[0], 5)
    assert np.array_equal(read_point_cache(pc2_by_hand(frames), "a.pc2"), frames)
    assert np.array_equal(read_point_cache(mdd_by_hand(frames, 30), "a.mdd"), frames)
    with pytest.raises(InputError, match="header claims 5 frames of 12 points"):
        read_point_cache(mdd_by_hand(frames, 30)[:-1], "a.mdd")


def test_trains_and_predicts_with_an_emotion_and_an_intensity(mead, tmp_path, capsys):
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from fxh_cli.predict import main as predict_main
    from fxh_cli.train import main as train_main

    root, built, out = mead
    run = str(tmp_path / "run")
    assert train_main([out, "-o", run, "--encoder", "tiny", "--epochs", "1", "--lr", "1e-3", "--freeze", "conv",
                       "--quiet"]) == 0
    cfg = json.load(open(os.path.join(run, "config.json")))["model"]
    assert cfg["emotions"] == list(EMOTIONS) and cfg["intensities"] == list(INTENSITIES)
    wav = built["expected"][SUBJECTS[1], "happy_2_001"]
    speech = tmp_path / "speech.wav"
    speech.write_bytes(wav_bytes(np.tile(wav[1], 3), 16000))  # 3 × 9 frames of audio
    pred = str(tmp_path / "pred.npy")
    capsys.readouterr()
    assert predict_main([run, str(speech), "-o", pred, "--subject", "W009", "--emotion", "happy", "--intensity", "2",
                         "--json", "--device", "cpu"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["emotion"], r["intensity"], r["frames"]) == ("happy", 2, 27)
    assert np.load(pred).shape == (27, VERTICES, 3)
    angry = str(tmp_path / "angry.npy")
    assert predict_main([run, str(speech), "-o", angry, "--subject", "W009", "--emotion", "angry", "--intensity", "1",
                         "--quiet", "--device", "cpu"]) == 0
    assert not np.array_equal(np.load(angry), np.load(pred))  # the conditioning reaches the output
    for bad, needle in ((["--emotion", "sad"], "emotion 'sad' is not one the model was trained with"),
                        (["--emotion", "happy", "--intensity", "7"], "intensity 7 is not one")):
        capsys.readouterr()
        assert predict_main([run, str(speech), "-o", str(tmp_path / "x.npy"), *bad, "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
