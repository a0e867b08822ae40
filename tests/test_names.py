"""Names from the outside world (fxh_data/io/names.py): control characters and non-UTF-8 bytes are
escaped in messages, and subject names cannot escape into sample keys."""

import json
import os

import numpy as np
from conftest import corpus_archives
from kit import (
    OPTS,
    cli,
)

from fxh_data.prepare.pipeline import PrepareOptions, prepare


def test_names_with_control_characters_and_non_utf8_bytes_are_escaped(tiny_corpus, tmp_path):
    import tarfile

    corpus = tmp_path / "corpus"
    with tarfile.open(corpus_archives(tiny_corpus)[0]) as tf:
        tf.extractall(corpus, filter="data")
    os.symlink(os.path.join(tiny_corpus, "rest.tgz"), corpus / "rest.tgz")  # the audio: samples get written
    evil = "faces/F1/\x1b]0;pwned\x07\x1b[2J.vl"
    (corpus / "faces" / "F1" / "\x1b]0;pwned\x07\x1b[2J.vl").write_bytes(b"x")
    (corpus / "faces" / "F1" / "01" / "frame_\x1b[31m.vl").parent.mkdir(parents=True, exist_ok=True)
    (corpus / "faces" / "F1" / "01" / "frame_\x1b[31m.vl").write_bytes(b"x")
    os.makedirs(os.fsencode(corpus / "audio"), exist_ok=True)
    with open(os.path.join(os.fsencode(corpus / "audio"), b"F1_\xff\xfe_cut.wav"), "wb") as f:
        f.write(b"x")
    with open(os.path.join(os.fsencode(corpus), b"notes-\xe9.txt"), "wb") as f:
        f.write(b"x")
    r = cli("prepare", str(corpus), "-o", str(tmp_path / "ds"))
    for stream in (r.stdout, r.stderr):
        assert "\x1b" not in stream and "\x07" not in stream
    assert "Traceback" not in r.stderr
    raw = (tmp_path / "ds" / "manifest.json").read_bytes()
    m = json.loads(raw.decode("utf-8"))  # valid UTF-8 JSON
    text = json.dumps(m)
    assert "F1_\\\\xff\\\\xfe_cut.wav" in text and "notes-\\\\xe9.txt" in text
    assert "\\\\x1b[31m" in text and evil not in text


def test_subject_names_from_pickles_and_file_names_cannot_escape_into_keys(tmp_path):
    from kit import write_vocaset

    pcm = (np.sin(np.arange(22000) / 9.0) * 9000).astype(np.int16)
    folder = tmp_path / "voca"
    write_vocaset(str(folder), {("FaceTalk_170728_03272_TA", "sentence01"): (20, 0.34)},
                  extra_index={"../../evil": {"sentence02": {1: 0}}, "a.b": {"sentence02": {1: 0}}},
                  extra_audio={"../../evil": {"sentence02": {"audio": pcm, "sample_rate": 22000}}})
    m = prepare([str(folder)], str(tmp_path / "ds"), PrepareOptions(corpus="vocaset", **OPTS)).manifest
    assert [s.key for s in m.samples] == ["FaceTalk_170728_03272_TA_01"]
    bad = {r.source for r in m.rejected if r.reason == "unknown_name" and "is not usable" in r.message}
    assert bad == {"voca/subj_seq_to_idx.pkl[../../evil]", "voca/subj_seq_to_idx.pkl[a.b]",
                   "voca/raw_audio_fixed.pkl[../../evil]"}
    ff = tmp_path / "ff"
    (ff / "wav").mkdir(parents=True)
    (ff / "wav" / "F.1_01.wav").write_bytes(b"x")
    m = prepare([str(ff)], str(tmp_path / "ds2"), PrepareOptions(corpus="faceformer", **OPTS)).manifest
    assert [r.source for r in m.rejected if r.reason == "unknown_name"] == ["ff/wav/F.1_01.wav"]
