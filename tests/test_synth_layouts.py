"""fxh-data synth --layout: each corpus layout the README shows, prepared as it comes."""

import csv
import os

import numpy as np
import pytest
import soundfile as sf

from fxh_cli.data import main
from fxh_data.assets import SPEECH_WAV
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.prepare.synth import TABLE_FIRST_FRAME, VOCASET_SUBJECTS


def test_the_table_layout_numbers_frames_as_blender_and_prepares_whole(tmp_path, capsys):
    corpus, out = tmp_path / "MEAD", str(tmp_path / "ds")
    assert main(["synth", str(corpus), "--layout", "table", "--subjects", "2", "--seconds", "0.2", "--quiet"]) == 0
    rows = list(csv.DictReader(open(corpus / "LIST.csv")))
    assert len(rows) == 14 and rows[0]["sequence"] == "neutral_1_001"
    frames = sorted(os.listdir(corpus / rows[1]["frames"]))
    assert frames[0] == f"angry_1_001_{TABLE_FIRST_FRAME:06d}.obj"
    assert frames == [f"angry_1_001_{i:06d}.obj" for i in range(TABLE_FIRST_FRAME, TABLE_FIRST_FRAME + len(frames))]
    assert main(["prepare", "--from", "table", str(corpus / "LIST.csv"), "-o", out, "--quiet"]) == 0
    ds = PreparedDataset(out)
    assert len(ds.keys()) == 14 and ds.manifest.skipped == () and ds.subjects == ["M003", "W009"]
    assert ds.manifest.synthetic
    assert ds.emotions == ["angry", "happy", "neutral"]
    assert sorted(ds.split("test", "given")) == ["M003_S_happy_2_002", "W009_S_happy_2_002"]


def test_vocaset_as_distributed_and_its_trainers_layout_hold_the_same_sequences(tmp_path):
    voca, ff = str(tmp_path / "VOCASET"), str(tmp_path / "FaceFormer" / "vocaset")
    for folder, layout in ((voca, "vocaset"), (ff, "faceformer")):
        assert main(["synth", folder, "--layout", layout, "--subjects", "2", "--sentences", "1,3",
                     "--seconds", "0.3", "--quiet"]) == 0
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    assert main(["prepare", "--from", "vocaset", voca, "-o", a, "--quiet"]) == 0
    assert main(["prepare", "--from", "faceformer", ff, "--source-fps", "60", "--fps", "30", "-o", b, "--quiet"]) == 0
    da, db = PreparedDataset(a), PreparedDataset(b)
    keys = [f"{s}_{n}" for s in sorted(VOCASET_SUBJECTS[:2]) for n in ("01", "03")]
    assert da.keys() == db.keys() == keys and da.manifest.synthetic and db.manifest.synthetic
    for k in keys:
        np.testing.assert_array_equal(np.asarray(da[k].vertices), np.asarray(db[k].vertices))
        np.testing.assert_allclose(da[k].audio_full, db[k].audio_full, atol=1e-4)  # both 16-bit at 22 kHz
        assert da[k].vertices.shape[1] == 5023


def test_the_bundled_recording_is_one_command_away(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "s"), "--layout", "speech"]) == 0
    assert (tmp_path / "s" / "speech.wav").read_bytes() == open(SPEECH_WAV, "rb").read()
    assert capsys.readouterr().out == (f"wrote {tmp_path / 's' / 'speech.wav'}: the bundled real speech recording "
                                       "(FaceFormer's demo/wav/test.wav, MIT; 11.5 s at 44.1 kHz)\n")


def test_a_layout_given_biwi_subject_names_is_one_line(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "v"), "--layout", "vocaset", "--subjects", "F1,F2"]) == 2
    assert capsys.readouterr().err == ("fxh-data synth: error: --layout vocaset takes a count of subjects, "
                                       "not 'F1,F2'\n")
    assert main(["synth", str(tmp_path / "v"), "--layout", "vocaset", "--sentences", "41"]) == 2
    assert capsys.readouterr().err == "fxh-data synth: error: '41': sentence ids are 1–40\n"
    assert not os.path.exists(tmp_path / "v")


def test_synth_again_into_its_own_corpus_leaves_no_archive_of_the_earlier_one(tmp_path):
    from fxh_data.prepare.synth import SynthOptions, synth

    out = str(tmp_path / "c")
    synth(out, SynthOptions(subjects=("F1", "M3"), sentences=(1,), seconds=0.2), progress=False)
    assert "faces02.tgz" in os.listdir(out)
    synth(out, SynthOptions(subjects=("F1",), sentences=(1,), seconds=0.2), progress=False)
    assert sorted(n for n in os.listdir(out) if n.endswith(".tgz")) == ["faces01.tgz", "rest.tgz"]


# --- the motion layouts (fxh_data/prepare/synth_motion.py): weights, parameters, a rig, a model ------------------

MOTION_LAYOUTS = ("livelink", "arkit-table", "artalk", "arkit-rig", "flame-model")


def _synth(folder, layout: str, *more: str) -> None:
    assert main(["synth", str(folder), "--layout", layout, "--quiet", *more]) == 0


def _frame_rms(path: str, fps: int) -> np.ndarray:
    """(T,) the loudness of each frame of a wav (as the weights are made from)."""
    x, rate = sf.read(path, dtype="float64")
    per = rate // fps
    n = len(x) // per
    return np.sqrt((x[: n * per].reshape(n, per) ** 2).mean(1))


def test_livelink_takes_are_the_apps_folders_and_prepare_with_the_weights_they_hold(tmp_path):
    from fxh_data.corpora.livelink import parse_take, take_file
    from fxh_data.motion.channels import ARKIT52, LIVE_LINK_ROTATIONS

    corpus, out = tmp_path / "takes", str(tmp_path / "ds")
    _synth(corpus, "livelink", "--seconds", "4", "--sentences", "1-2")
    assert (corpus / "README-SYNTHETIC.txt").read_text().startswith("SYNTHETIC DATA made by `fxh-data synth "
                                                                    "--layout livelink`")
    folders = sorted(p.name for p in corpus.iterdir() if p.is_dir())
    assert folders == ["20260101_S01_1", "20260102_S02_1", "20260201_S01_1", "20260202_S02_1"]
    assert sorted(os.listdir(corpus / "20260201_S01_1")) == ["S01_1_Maya_iPad.csv", "S01_1_Maya_iPad.wav"]
    data = (corpus / "20260101_S01_1" / "S01_1_Evans_iPhone.csv").read_bytes()
    assert data.split(b"\n", 1)[0].decode().split(",") == ["Timecode", "BlendShapeCount", *ARKIT52,
                                                           *LIVE_LINK_ROTATIONS]
    take = parse_take(data, "S01_1_Evans_iPhone.csv")
    assert (take.timecode_rate, take.step, take.fps) == (60, 2, 30)
    w = take.weights
    assert w.min() >= 0 and w.max() <= 1 and 102 <= len(w) <= 138  # 4 s ± 15 % at 30 rows a second
    rms = _frame_rms(str(corpus / "20260101_S01_1" / "S01_1_Evans_iPhone.wav"), 30)[:len(w)]
    jaw, close = w[:, ARKIT52.index("JawOpen")], w[:, ARKIT52.index("MouthClose")]
    assert np.corrcoef(jaw, rms)[0, 1] > 0.9 and np.corrcoef(close, rms)[0, 1] < -0.9
    assert w[:, ARKIT52.index("EyeBlinkLeft")].max() > 0.9 and np.ptp(w[:, ARKIT52.index("BrowInnerUp")]) > 0.01
    assert main(["prepare", "--from", "livelink", str(corpus), "-o", out, "--quiet"]) == 0
    assert main(["validate", out, "--quiet"]) == 0
    ds = PreparedDataset(out)
    assert ds.manifest.synthetic and ds.subjects == ["Evans_iPhone", "Maya_iPad"] and len(ds.keys()) == 4
    assert ds.manifest.fps == 30 and ds.manifest.motion.channels == ARKIT52 and ds.manifest.skipped == ()
    tf = take_file("S01_1_Evans_iPhone.csv")
    np.testing.assert_array_equal(ds[f"{tf.subject}_S_{tf.sequence}"].motion, w)


def test_the_arkit_table_prepares_with_its_one_take_in_another_column_order(tmp_path, capsys):
    from fxh_data.motion.channels import ARKIT52

    corpus, out = tmp_path / "arkit", str(tmp_path / "ds")
    _synth(corpus, "arkit-table", "--seconds", "1")
    assert (corpus / "LIST.csv").read_text().splitlines() == [
        "subject,sequence,motion,channels,audio,fps,split",
        "P01,sentence01,motion/P01_sentence01.npy,arkit52.txt,audio/P01_sentence01.wav,25,train",
        "P01,sentence02,motion/P01_sentence02.npy,arkit52.txt,audio/P01_sentence02.wav,25,test",
        "P02,sentence01,motion/P02_sentence01.npy,arkit52.txt,audio/P02_sentence01.wav,25,train",
        "P02,sentence02,motion/P02_sentence02.npy,shuffled_channels.txt,audio/P02_sentence02.wav,25,test"]
    assert tuple((corpus / "arkit52.txt").read_text().split()) == ARKIT52
    shuffled = (corpus / "shuffled_channels.txt").read_text().split()
    assert sorted(shuffled) == sorted(ARKIT52) and tuple(shuffled) != ARKIT52
    capsys.readouterr()
    assert main(["prepare", "--from", "table", str(corpus / "LIST.csv"), "-o", out, "--quiet"]) == 0
    assert "reordered P02_S_sentence02: 50 of its 52 channels were in another order" in capsys.readouterr().out
    assert main(["validate", out, "--quiet"]) == 0
    ds = PreparedDataset(out)
    assert ds.manifest.synthetic  # LIST.csv given by itself: the marker beside it
    assert ds.keys() == ["P01_S_sentence01", "P01_S_sentence02", "P02_S_sentence01", "P02_S_sentence02"]
    raw = np.load(corpus / "motion" / "P02_sentence02.npy")
    assert raw.dtype == np.float32 and raw.min() >= 0 and raw.max() <= 1
    np.testing.assert_array_equal(ds["P02_S_sentence02"].motion, raw[:, [shuffled.index(n) for n in ARKIT52]])
    np.testing.assert_array_equal(ds["P01_S_sentence01"].motion, np.load(corpus / "motion" / "P01_sentence01.npy"))


def test_the_artalk_layout_prepares_with_the_maintainers_splits(tmp_path):
    import json

    corpus, out = tmp_path / "ARTalk", str(tmp_path / "ds")
    _synth(corpus, "artalk", "--subjects", "2", "--sentences", "1-2", "--seconds", "1")
    meta = json.loads((corpus / "metadata.json").read_text())
    assert [[split, [n for n, _ in meta[split]]] for split in meta] == [
        ["train", ["clip_000", "clip_001"]], ["val", ["clip_002"]], ["test", ["clip_003"]]]
    motion = np.load(corpus / "motions" / "clip_000.npy")
    assert motion.dtype == np.float32 and motion.shape == (meta["train"][0][1], 106)
    assert sf.info(str(corpus / "audios" / "clip_000.wav")).samplerate == 16000
    rms = _frame_rms(str(corpus / "audios" / "clip_000.wav"), 25)[:len(motion)]
    assert motion[:, 103].min() >= 0 and np.corrcoef(motion[:, 103], rms)[0, 1] > 0.9  # jaw_rx opens with it
    assert main(["prepare", "--from", "artalk", str(corpus), "-o", out, "--quiet"]) == 0
    assert main(["validate", out, "--quiet"]) == 0
    ds = PreparedDataset(out)
    assert ds.manifest.synthetic and ds.split("test", "given") == ["ARTalk_S_clip_003"]
    np.testing.assert_array_equal(ds["ARTalk_S_clip_000"].motion, motion)


def test_the_rig_loads_each_target_a_local_motion_of_its_part_and_decodes_a_livelink_dataset_and_fits_back(tmp_path):
    from fxh_data.motion.channels import ARKIT52
    from fxh_data.motion.rig import load_rig

    _synth(tmp_path / "rig", "arkit-rig")
    rig = load_rig(str(tmp_path / "rig"))
    assert rig.names == ARKIT52 and rig.deltas.shape == (52, 896, 3) and rig.faces.shape == (1674, 3)
    size = np.abs(rig.deltas).max(axis=(1, 2))
    assert size.min() > 1e-3 and size.max() <= 0.012  # metres: every target moves, none by more than 12 mm
    y, x = rig.neutral[:, 1], rig.neutral[:, 0]
    mouth_line = y.min() + 0.35 * np.ptp(y)
    jaw = rig.deltas[ARKIT52.index("JawOpen")]
    assert jaw[:, 1].max() <= 0 and np.abs(jaw[y > mouth_line]).max() == 0
    assert jaw[:, 1].min() == pytest.approx(-0.012, abs=1e-6)  # twice RIG_AMPLITUDE at the chin
    blink = rig.deltas[ARKIT52.index("EyeBlinkLeft")]
    moved = np.linalg.norm(blink, axis=1) > 0.1 * np.abs(blink).max()
    assert blink[:, 1].min() < 0 and (x[moved] > 0).all() and (y[moved] > np.median(y)).all()  # the left eye, down
    assert moved.mean() < 0.1  # local
    for a, b in (("JawLeft", 1), ("JawRight", -1)):
        assert np.sign(rig.deltas[ARKIT52.index(a)][:, 0].sum()) == b
    corpus, ds_path, out = tmp_path / "takes", str(tmp_path / "ds"), str(tmp_path / "vertices")
    _synth(corpus, "livelink", "--seconds", "0.5")
    assert main(["prepare", "--from", "livelink", str(corpus), "-o", ds_path, "--quiet"]) == 0
    assert main(["decode", ds_path, "--rig", str(tmp_path / "rig"), "-o", out, "--quiet"]) == 0
    weights, vertices = PreparedDataset(ds_path), PreparedDataset(out)
    assert vertices.keys() == weights.keys()
    for key in weights.keys():
        np.testing.assert_allclose(np.asarray(vertices[key].vertices), rig.decode(weights[key].motion), atol=1e-6)
    refit = str(tmp_path / "refit")  # the targets are independent: the weights come back
    assert main(["fit", out, "--rig", str(tmp_path / "rig"), "-o", refit, "--quiet"]) == 0
    fitted = PreparedDataset(refit)
    for key in weights.keys():
        np.testing.assert_allclose(fitted[key].motion, weights[key].motion, atol=1e-5)


def test_the_flame_model_is_flame_2023s_pickle_and_decodes_the_artalk_dataset(tmp_path):
    import pickle

    scipy_sparse = pytest.importorskip("scipy.sparse")
    from fxh_data.motion.flame import load_flame
    from fxh_data.prepare.synth_motion import FLAME_MODEL_FILE, flame_pickle, synthetic_flame

    _synth(tmp_path / "flame", "flame-model", "--seed", "3")
    path = tmp_path / "flame" / FLAME_MODEL_FILE
    assert FLAME_MODEL_FILE == "SYNTHETIC_flame2023.pkl"
    assert "Not the FLAME model" in (tmp_path / "flame" / "README-SYNTHETIC.txt").read_text()
    arrays = synthetic_flame(3)
    expected = dict(arrays, J_regressor=scipy_sparse.csc_matrix(arrays["J_regressor"]))
    assert path.read_bytes() == flame_pickle(arrays) == pickle.dumps(expected, protocol=4)  # as scipy pickles it
    model = load_flame(str(path))
    assert model.shapedirs.shape == (5023, 3, 400) and model.posedirs.shape == (5023, 3, 36)
    assert model.faces.shape == (9976, 3) and model.parents == (-1, 0, 1, 1, 1)
    np.testing.assert_array_equal(model.j_regressor, arrays["J_regressor"])
    corpus, ds_path, out = tmp_path / "ARTalk", str(tmp_path / "ds"), str(tmp_path / "vertices")
    _synth(corpus, "artalk", "--seconds", "0.4")
    assert main(["prepare", "--from", "artalk", str(corpus), "-o", ds_path, "--quiet"]) == 0
    assert main(["decode", ds_path, "--flame", str(path), "-o", out, "--quiet"]) == 0
    params, vertices = PreparedDataset(ds_path), PreparedDataset(out)
    key = params.keys()[0]
    np.testing.assert_allclose(np.asarray(vertices[key].vertices),
                               model.decode(params[key].motion, params.manifest.motion), atol=1e-6)


@pytest.mark.parametrize("layout", MOTION_LAYOUTS)
def test_the_same_options_give_the_same_bytes(tmp_path, layout):
    more = ["--seconds", "0.3"] if layout not in ("arkit-rig", "flame-model") else []
    for name, seed in (("a", "1"), ("b", "1"), ("c", "2")):
        _synth(tmp_path / name, layout, "--seed", seed, *more)

    def files(folder):
        return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}

    a, b, c = (files(tmp_path / n) for n in "abc")
    assert a == b and len(a) > 2
    data = [k for k in a if not k.startswith(("README", "fxh-synthetic", ".fxh"))]
    assert any(a[k] != c[k] for k in data)  # another seed, other data


def test_a_motion_layout_of_too_many_subjects_is_one_line(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "t"), "--layout", "livelink", "--subjects", "7"]) == 2
    assert capsys.readouterr().err == "fxh-data synth: error: the livelink layout has up to 6 subjects; asked for 7\n"
    assert not os.path.exists(tmp_path / "t")
