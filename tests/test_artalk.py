"""The ARTalk corpus (fxh_data/corpora/artalk.py): its training layout, synthetic."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

from fxh_cli.data import main as data_main
from fxh_data.corpora.artalk import REPRESENTATION, BadClip, Clip, parse_metadata, read_motion
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import InputError
from tests.kit import noise_audio, write_artalk

SRC = "metadata.json"


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def test_representation_is_flame_exp100_global_jaw():
    assert REPRESENTATION.width == 106
    assert REPRESENTATION.channels[99:103] == ("exp_099", "global_rx", "global_ry", "global_rz")
    assert REPRESENTATION.channels[103:] == ("jaw_rx", "jaw_ry", "jaw_rz")
    assert REPRESENTATION.describe() == "parameters: FLAME 2020, exp 100, pose global+jaw (106 numbers), shape 0"


def test_metadata_of_the_maintainer_splits_form():
    doc = {"train": [["clip_a", 120], ["clip_b", 80]], "test": [["clip_c", 50]]}
    assert parse_metadata(json.dumps(doc).encode(), SRC) == [
        Clip("clip_a", "audios/clip_a.wav", "motions/clip_a.npy", "train", 120),
        Clip("clip_b", "audios/clip_b.wav", "motions/clip_b.npy", "train", 80),
        Clip("clip_c", "audios/clip_c.wav", "motions/clip_c.npy", "test", 50)]


def test_metadata_of_the_list_form():
    doc = [{"audio_path": "audios/s1.wav", "motion_path": "motions/s1.npy", "duration": 5.2},
           {"audio_path": "a/../audios/s2.wav", "motion_path": "motions/s2.npy"}]
    assert parse_metadata(json.dumps(doc).encode(), SRC) == [
        Clip("s1", "audios/s1.wav", "motions/s1.npy"), Clip("s2", "audios/s2.wav", "motions/s2.npy")]


def test_bad_records_each_one_line_the_rest_read():
    doc = {"train": [["ok", 10], ["bad name", 10], ["ok", 12], ["x", 0], "junk"], "val": [["v1", 3]]}
    assert parse_metadata(json.dumps(doc).encode(), SRC) == [
        Clip("ok", "audios/ok.wav", "motions/ok.npy", "train", 10),
        BadClip(f"{SRC}[train][1]", "clip name 'bad name' is not usable (letters, digits, '_' and '-', starting "
                                    "with a letter or digit, at most 64)", "unknown_name"),
        BadClip(f"{SRC}[train][2]", f"clip 'ok' again (first at {SRC}[train][0]); not read", "duplicate"),
        BadClip(f"{SRC}[train][3]", '["x", 0] is not [clip_key, seq_length ≥ 1]'),
        BadClip(f"{SRC}[train][4]", "'junk' is not [clip_key, seq_length ≥ 1]"),
        Clip("v1", "audios/v1.wav", "motions/v1.npy", "val", 3)]
    listed = [{"audio_path": "/etc/passwd", "motion_path": "motions/a.npy"},
              {"audio_path": "audios/b.wav", "motion_path": "../b.npy"}, {"audio": "x"}]
    assert parse_metadata(json.dumps(listed).encode(), SRC) == [
        BadClip(f"{SRC}[0]", "path '/etc/passwd' is outside the metadata's folder"),
        BadClip(f"{SRC}[1]", "path '../b.npy' is outside the metadata's folder"),
        BadClip(f"{SRC}[2]", '{"audio": "x"} is not {"audio_path": …, "motion_path": …}')]


def test_unreadable_metadata_one_line():
    for data, message in ((b"{", "not JSON (Expecting property name enclosed in double quotes: line 1 column 2 "
                                 "(char 1))"),
                          (b'{"train": [], "holdout": []}', "split 'holdout' is not one of train, val, test"),
                          (b'"x"', 'neither a list of {audio_path, motion_path} records nor {"train"/"val"/"test": '
                                   '[[clip_key, seq_length], …]}')):
        with pytest.raises(InputError) as exc:
            parse_metadata(data, SRC)
        assert str(exc.value) == f"{SRC}: {message}"


def test_motion_read_exactly_and_its_hostile_variants():
    m = np.random.default_rng(0).normal(0, 0.3, (9, 106))
    np.testing.assert_array_equal(read_motion(_npy(m), "motions/a.npy", 9), m.astype(np.float32))
    np.testing.assert_array_equal(read_motion(_npy(np.asfortranarray(m)), "motions/a.npy"), m.astype(np.float32))
    cases = [(_npy(m[:, :108 - 3]), "array float64 (9, 105), expected (T, 106) floats: 100 expression and 6 pose "
                                   "numbers (global, jaw) a frame"),
             (_npy(m)[:-8], "the .npy header claims (9, 106) float64 (7632 bytes) but 7624 bytes follow it"),
             (b"not an npy", "not a readable .npy (the magic string is not correct; expected b'\\x93NUMPY', got "
                             "b'not an')")]
    for data, message in cases:
        with pytest.raises(InputError) as exc:
            read_motion(data, "motions/a.npy")
        assert str(exc.value) == f"motions/a.npy: {message}"
    with pytest.raises(InputError) as exc:
        read_motion(_npy(m), "motions/a.npy", 10)
    assert str(exc.value) == "motions/a.npy: 9 frames, but metadata.json gives seq_length 10"
    m[4, 7] = np.nan
    with pytest.raises(InputError) as exc:
        read_motion(_npy(m), "motions/a.npy")
    assert str(exc.value) == "motions/a.npy[4]: non-finite parameters (NaN or Inf)"


# --- end to end: a synthetic ARTalk folder → prepare → validate → read back ----------------------------------


def _clip(frames: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(0, 0.3, (frames, 106)).astype(np.float32), noise_audio(frames / 25, 16000, seed)


@pytest.fixture(scope="module")
def artalk(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("artalk"))
    good = {"clip_a": _clip(50, 0), "clip_b": _clip(40, 1), "clip_c": _clip(30, 2)}
    bad = {"wide": (np.zeros((30, 112), np.float32), noise_audio(30 / 25, 16000, 3)), "short": _clip(30, 4)}
    write_artalk(root, {**good, **bad}, {"clip_a": "train", "clip_b": "train", "clip_c": "test", "wide": "train",
                                         "short": "val"}, lengths={"short": 31})
    with open(os.path.join(root, "metadata.json")) as f:
        meta = json.load(f)
    meta["val"] += [["no_files", 20], ["bad name", 20]]
    with open(os.path.join(root, "metadata.json"), "w") as f:
        json.dump(meta, f)
    out = str(tmp_path_factory.mktemp("prepared") / "ds")  # metadata.json given: no other file is walked
    assert data_main(["prepare", "--from", "artalk", os.path.join(root, "metadata.json"), "-o", out, "--quiet",
                      "--json"]) == 0
    return root, good, out


def test_clips_prepare_validate_and_read_back_exactly_in_their_splits(artalk):
    _, good, out = artalk
    assert data_main(["validate", out, "--quiet"]) == 0
    ds = PreparedDataset(out)
    assert ds.manifest.motion == REPRESENTATION
    for name, (motion, _) in good.items():
        s = ds[f"ARTalk_S_{name}"]
        assert s.motion.dtype == np.float32
        np.testing.assert_array_equal(s.motion, motion)
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert m["splits"]["given"] == {"train": ["ARTalk_S_clip_a", "ARTalk_S_clip_b"], "test": ["ARTalk_S_clip_c"]}


def test_bad_clips_each_one_line_the_rest_prepared(artalk):
    root, _, out = artalk
    m = json.load(open(os.path.join(out, "manifest.json")))
    skipped = {(s["key"], s["source"], s["reason"], s["message"]) for s in m["skipped"]}
    assert skipped == {
        ("ARTalk_S_no_files", "motions/no_files.npy", "unreadable", "no such file (listed at metadata.json[val][1])"),
        ("ARTalk_S_short", "motions/short.npy", "unreadable", "30 frames, but metadata.json gives seq_length 31"),
        ("ARTalk_S_wide", "motions/wide.npy", "unreadable", "array float32 (30, 112), expected (T, 106) floats: 100 "
                                                            "expression and 6 pose numbers (global, jaw) a frame")}
    rejected = {(r["source"], r["reason"], r["message"]) for r in m["rejected"]}
    assert rejected == {
        ("audios/no_files.wav", "unreadable", "no such file (listed at metadata.json[val][1])"),
        ("metadata.json[val][2]", "unknown_name", "clip name 'bad name' is not usable (letters, digits, '_' and '-', "
                                                  "starting with a letter or digit, at most 64)")}
    assert m["counts"] == {"input_sequences": 6, "written": 3, "skipped": 3}
