"""Bad input: a clear one-line reason per item, the rest of the corpus still prepared, inputs untouched."""

import glob
import hashlib
import io
import os
import tarfile

import numpy as np
from kit import frames_around, noise_audio, obj_bytes, small_face, tar_bytes, vl_bytes, wav_bytes, write_tgz

from fxh_cli.data import main


def seq_tar(frames, names=None):
    names = names or [f"frame_{i + 1:03d}.vl" for i in range(len(frames))]
    return tar_bytes({n: vl_bytes(f) for n, f in zip(names, frames, strict=True)})


def build(root):
    template, faces = small_face()
    f = frames_around(template, 8)
    nan = f.copy()
    nan[3, 5, 1] = np.nan
    bad_vl = {f"frame_{i + 1:03d}.vl": vl_bytes(x) for i, x in enumerate(f)}
    bad_vl["frame_001.vl"] = bad_vl["frame_001.vl"][:-7]
    members = {
        "faces/F1.obj": obj_bytes(template, faces),
        "faces/F1/01.tar": seq_tar(f),
        "faces/F1/02.tar": seq_tar(np.delete(f, 4, 0), [f"frame_{i:03d}.vl" for i in (1, 2, 3, 4, 6, 7, 8)]),
        "faces/F1/03.tar": tar_bytes(bad_vl),
        "faces/F1/04.tar": tar_bytes({"frame_001.vl": vl_bytes(f[0]), "04/frame_001.vl": vl_bytes(f[1])}),
        "faces/F1/05.tar": seq_tar(nan),
        "faces/F1/06.tar": seq_tar(frames_around(small_face(n=31)[0], 8)),
        "faces/F1/08.tar": seq_tar(f),
        "faces/F9/01.tar": seq_tar(f),
        "faces/F1/e41.tar": seq_tar(f),
    }
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
        for name, kind in (("faces/link.tar", tarfile.SYMTYPE), ("faces/hard.tar", tarfile.LNKTYPE),
                           ("faces/dev", tarfile.CHRTYPE)):
            info = tarfile.TarInfo(name)
            info.type = kind
            info.linkname = "/etc/passwd"
            tf.addfile(info)
        evil = b"owned"
        for name in ("../evil.txt", "/abs/evil.txt"):
            info = tarfile.TarInfo(name)
            info.size = len(evil)
            tf.addfile(info, io.BytesIO(evil))
    (root / "faces01.tgz").write_bytes(buf.getvalue())
    audio = {f"audio/F1_{s:02d}_cut.wav": wav_bytes(noise_audio(8 / 25, 44100), 44100) for s in range(1, 8)}
    audio["audio/F1_08_cut.wav"] = b"RIFF....this is not audio"
    write_tgz(str(root / "rest.tgz"), audio)
    # A damaged archive: cut short in the middle of its second sequence.
    whole = tar_bytes({"faces/F2.obj": obj_bytes(template, faces), "faces/F2/01.tar": seq_tar(f),
                       "faces/F2/02.tar": seq_tar(f)}, gz=True)
    (root / "faces02.tgz").write_bytes(whole[: int(len(whole) * 0.8)])
    (root / "faces03.tgz").write_bytes(b"not gzip at all")


def digests(root):
    return {p: hashlib.sha256(open(p, "rb").read()).hexdigest() for p in sorted(glob.glob(str(root / "*")))}


def test_bad_inputs_are_reported_and_the_rest_prepared(tmp_path, capsys):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    build(corpus)
    before = digests(corpus)
    out = tmp_path / "out"
    code = main(["prepare", *sorted(glob.glob(str(corpus / "*.tgz"))), "-o", str(out), "--jobs", "2", "--quiet"])
    printed = capsys.readouterr().out
    assert code == 0
    import json

    m = json.load(open(out / "manifest.json"))
    reasons = {r["key"]: (r["reason"], r["message"], r["source"]) for r in m["skipped"]}
    assert [s["key"] for s in m["samples"]] == ["F1_01"]
    assert reasons["F1_02"][0] == "unreadable" and reasons["F1_02"][1] == "frames 1–8: 5 missing"
    assert reasons["F1_03"][0] == "unreadable" and reasons["F1_03"][2] == "faces01.tgz:faces/F1/03.tar:frame_001.vl"
    assert "appears twice" in reasons["F1_04"][1]
    assert reasons["F1_05"][0] == "non_finite" and reasons["F1_05"][2].endswith("frame_004.vl")
    assert reasons["F1_06"][0] == "vertex_count"
    assert reasons["F1_07"][0] == "missing_scan"
    assert reasons["F1_08"][0] == "unreadable" and reasons["F1_08"][2] == "rest.tgz:audio/F1_08_cut.wav"
    assert "Format not recognised" in reasons["F1_08"][1] and "0x" not in reasons["F1_08"][1]
    # faces02.tgz is cut short inside F2/01: its template before the damage is read, the rest reported
    assert reasons["F2_01"][0] == "unreadable" and reasons["F2_01"][2] == "faces02.tgz:faces/F2/01.tar"
    rejected = {(r["source"], r["reason"]) for r in m["rejected"]}
    assert ("faces01.tgz:faces/link.tar", "unsafe_member") in rejected
    assert ("faces01.tgz:faces/hard.tar", "unsafe_member") in rejected
    assert ("faces01.tgz:faces/dev", "unsafe_member") in rejected
    assert ("faces01.tgz:../evil.txt", "unsafe_member") in rejected
    assert ("faces01.tgz:/abs/evil.txt", "unsafe_member") in rejected
    assert ("faces01.tgz:faces/F9/01.tar", "unknown_name") in rejected
    assert ("faces01.tgz:faces/F1/e41.tar", "unknown_name") in rejected
    assert ("faces02.tgz", "unreadable") in rejected
    assert ("faces03.tgz", "unreadable") in rejected
    assert m["counts"]["written"] + m["counts"]["skipped"] == m["counts"]["input_sequences"]
    # every problem is one printed line naming the file
    for key in ("F1_02", "F1_03", "F1_05", "F1_08"):
        lines = [ln for ln in printed.splitlines() if f"skipped {key}:" in ln]
        assert len(lines) == 1 and reasons[key][2] in lines[0]
    # nothing was written outside the output folder, inputs are unchanged
    assert not (tmp_path / "evil.txt").exists() and not os.path.exists("/abs/evil.txt")
    assert digests(corpus) == before
    assert main(["validate", str(out), "--quiet"]) == 0


def test_nothing_usable_is_an_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("hello")
    code = main(["prepare", str(tmp_path / "empty"), "-o", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "no sequence could be written" in err
    assert not (tmp_path / "out").exists()  # a run that wrote nothing leaves no folder
