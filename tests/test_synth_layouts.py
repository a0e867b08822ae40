"""fxh-data synth --layout: each corpus layout the README shows, prepared as it comes."""

import csv
import os

import numpy as np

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
