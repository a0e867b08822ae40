"""The bad-input catalogue: every malformed input is generated here, prepared beside a good corpus,
and must give one line naming the file and the fault, with the good sequences still written and
the bad item accounted for in the manifest (skipped, rejected) — or, for unusual but valid
input, written correctly."""

import io
import json
import struct
import tarfile

import numpy as np
import pytest
from kit import frames_around, noise_audio, obj_bytes, small_face, tar_bytes, vl_bytes, wav_bytes

from fxh_cli.data import main

TEMPLATE, FACES = small_face()
T = 10
GOOD_FRAMES = frames_around(TEMPLATE, T)


def seq(frames=GOOD_FRAMES, names=None, blobs=None):
    """A sequence tar from frames (or from raw .vl blobs by member name)."""
    if blobs is None:
        names = names or [f"frame_{i + 1:03d}.vl" for i in range(len(frames))]
        blobs = {n: vl_bytes(f) for n, f in zip(names, frames, strict=True)}
    return tar_bytes(blobs)


def audio(seconds=T / 25 + 0.02, rate=44100, subtype="PCM_16", channels=1, signal=None):
    x = noise_audio(seconds, rate) if signal is None else signal
    if channels > 1:
        x = np.column_stack([x * (0.5 + 0.1 * c) for c in range(channels)])
    return wav_bytes(x, rate, subtype)


def frames_with(i, value):
    f = GOOD_FRAMES.copy()
    f[i, 3] = value
    return f


def vl_blobs(**override):
    blobs = {f"frame_{i + 1:03d}.vl": vl_bytes(f) for i, f in enumerate(GOOD_FRAMES)}
    blobs.update(override)
    return blobs


def special(name, kind, data=b"", linkname="/etc/passwd"):
    info = tarfile.TarInfo(name)
    info.type = kind
    info.linkname = linkname
    info.size = len(data) if kind == tarfile.REGTYPE else 0
    return info, data


def tgz(members):
    """members: name → bytes, or name → (TarInfo, data) for special members."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tf:
        for name, m in members.items():
            if isinstance(m, tuple):
                info, data = m
                tf.addfile(info, io.BytesIO(data) if info.isreg() else None)
            else:
                info = tarfile.TarInfo(name)
                info.size = len(m)
                tf.addfile(info, io.BytesIO(m))
    return buf.getvalue()


def bad_checksum_tar():
    data = bytearray(seq())
    data[148:156] = b"0000000\0"  # the first header's checksum field
    return bytes(data)


def lying_wav():
    w = bytearray(audio())
    i = w.find(b"data")
    n = struct.unpack("<I", w[i + 4:i + 8])[0]
    w[i + 4:i + 8] = struct.pack("<I", n * 10)
    return bytes(w)


def degenerate_obj():
    t = TEMPLATE.copy()
    t[:, 2] = 700.0
    return obj_bytes(t, FACES)


S3 = "faces/F1/03.tar"
A3 = "audio/F1_03_cut.wav"
# case → (extra archive members, or raw archive bytes; expectation)
CASES = {
    "vl truncated": ({S3: seq(blobs=vl_blobs(**{"frame_002.vl": vl_bytes(GOOD_FRAMES[1])[:-5]})), A3: audio()},
                     ("skipped", "F1_03", "unreadable", "frame_002.vl")),
    "vl padded": ({S3: seq(blobs=vl_blobs(**{"frame_004.vl": vl_bytes(GOOD_FRAMES[3]) + b"\0\0"})), A3: audio()},
                  ("skipped", "F1_03", "unreadable", "frame_004.vl")),
    "vl wrong vertex count": ({S3: seq(blobs=vl_blobs(**{"frame_005.vl": vl_bytes(GOOD_FRAMES[4][:-1])})), A3: audio()},
                              ("skipped", "F1_03", "vertex_count", "frame_005.vl")),
    "vl absurd vertex count": ({S3: seq(blobs=vl_blobs(**{"frame_001.vl": struct.pack("<I", 2**31) + b"\0" * 36})),
                                A3: audio()}, ("skipped", "F1_03", "unreadable", "frame_001.vl")),
    "vl NaN": ({S3: seq(frames_with(6, np.nan)), A3: audio()}, ("skipped", "F1_03", "non_finite", "frame_007.vl")),
    "vl Inf": ({S3: seq(frames_with(2, np.inf)), A3: audio()}, ("skipped", "F1_03", "non_finite", "frame_003.vl")),
    "vl empty": ({S3: seq(blobs=vl_blobs(**{"frame_008.vl": b""})), A3: audio()},
                 ("skipped", "F1_03", "unreadable", "frame_008.vl")),
    "frame missing in the middle": ({S3: seq(blobs={k: v for k, v in vl_blobs().items() if k != "frame_005.vl"}),
                                     A3: audio()}, ("skipped", "F1_03", "unreadable", "F1/03.tar")),
    "duplicated frame numbers": ({S3: seq(blobs={**vl_blobs(), "03/frame_002.vl": vl_bytes(GOOD_FRAMES[1])}),
                                  A3: audio()}, ("skipped", "F1_03", "unreadable", "frame_002.vl")),
    "non-numeric frame name": ({S3: seq(blobs={**vl_blobs(), "frame_abc.vl": vl_bytes(GOOD_FRAMES[0])}), A3: audio()},
                               ("rejected", "unknown_name", "frame_abc.vl")),
    "template missing": ({"faces/F2/01.tar": seq(), "audio/F2_01_cut.wav": audio()},
                         ("skipped", "F2_01", "missing_template", "F2")),
    "template unreadable": ({"faces/F2.obj": b"v 1 2\nf 1 2 3\n", "faces/F2/01.tar": seq(),
                             "audio/F2_01_cut.wav": audio()}, ("skipped", "F2_01", "missing_template", "F2.obj")),
    "template vertex count": ({"faces/F2.obj": obj_bytes(*small_face(n=31)), "faces/F2/01.tar": seq(),
                               "audio/F2_01_cut.wav": audio()}, ("skipped", "F2_01", "vertex_count", "F2/01.tar")),
    "template degenerate": ({"faces/F2.obj": degenerate_obj(), "faces/F2/01.tar": seq(),
                             "audio/F2_01_cut.wav": audio()}, ("skipped", "F2_01", "degenerate_template", "F2.obj")),
    "tgz truncated": (tgz({S3: seq(), A3: audio()})[:-4000], ("rejected", "unreadable", "case.tgz")),
    "not gzip": (b"PK\x03\x04 this is a zip, not a tgz" * 10, ("rejected", "unreadable", "case.tgz")),
    "tar with a bad checksum": ({S3: bad_checksum_tar(), A3: audio()}, ("skipped", "F1_03", "unreadable", "F1/03.tar")),
    "member with absolute path": ({"/tmp/fxh-abs.txt": b"x"}, ("rejected", "unsafe_member", "/tmp/fxh-abs.txt")),
    "member with ..": ({"../../fxh-up.txt": b"x"}, ("rejected", "unsafe_member", "../../fxh-up.txt")),
    "symlink member": ({"faces/F1/04.tar": special("faces/F1/04.tar", tarfile.SYMTYPE)},
                       ("rejected", "unsafe_member", "faces/F1/04.tar")),
    "hard link member": ({"faces/F1/05.tar": special("faces/F1/05.tar", tarfile.LNKTYPE, linkname="faces/F1/01.tar")},
                         ("rejected", "unsafe_member", "faces/F1/05.tar")),
    "device member": ({"dev/sda": special("dev/sda", tarfile.BLKTYPE)}, ("rejected", "unsafe_member", "dev/sda")),
    "fifo member": ({"faces/F1/06.tar": special("faces/F1/06.tar", tarfile.FIFOTYPE)},
                    ("rejected", "unsafe_member", "faces/F1/06.tar")),
    "audio empty": ({S3: seq(), A3: wav_bytes(np.zeros(0), 16000)}, ("skipped", "F1_03", "unreadable", A3)),
    "audio shorter than 400 samples": ({S3: seq(), A3: wav_bytes(np.full(300, 0.1), 16000)},
                                       ("skipped", "F1_03", "audio_too_short", A3)),
    "audio silent": ({S3: seq(), A3: audio(signal=np.zeros(int(0.42 * 44100)))},
                     ("skipped", "F1_03", "silent_audio", A3)),
    "audio not audio at all": ({S3: seq(), A3: b"RIFF\x10\x00\x00\x00WAVEjunkjunkjunk"},
                               ("skipped", "F1_03", "unreadable", A3)),
    "audio much longer than the scan": ({S3: seq(), A3: audio(seconds=3.0)}, ("skipped", "F1_03", "misaligned", A3)),
    "audio missing": ({S3: seq()}, ("skipped", "F1_03", "missing_audio", "F1")),
    "unknown subject": ({"faces/X9/01.tar": seq(), "audio/X9_01_cut.wav": audio()},
                        ("rejected", "unknown_name", "faces/X9/01.tar")),
    "unknown sequence": ({"faces/F1/e41.tar": seq()}, ("rejected", "unknown_name", "faces/F1/e41.tar")),
    # deterministic choice, documented: a .tar before a .tgz before loose frames, then by source path
    "duplicate sequence across archives": ({"faces/F1/01.tar": seq(frames_around(TEMPLATE, T, seed=9))},
                                           ("rejected", "duplicate", "faces01.tgz:faces/F1/01.tar")),
    # unusual but valid: must be written, with exactly T·640 samples
    "audio clipped": ({S3: seq(), A3: audio(signal=np.clip(noise_audio(0.42, 44100) * 8, -1, 1))},
                      ("written", "F1_03")),
    "audio 8-bit": ({S3: seq(), A3: audio(subtype="PCM_U8")}, ("written", "F1_03")),
    "audio 24-bit": ({S3: seq(), A3: audio(subtype="PCM_24")}, ("written", "F1_03")),
    "audio 32-bit float": ({S3: seq(), A3: audio(subtype="FLOAT")}, ("written", "F1_03")),
    "audio 8 kHz": ({S3: seq(), A3: audio(rate=8000)}, ("written", "F1_03")),
    "audio 96 kHz": ({S3: seq(), A3: audio(rate=96000)}, ("written", "F1_03")),
    "audio stereo": ({S3: seq(), A3: audio(channels=2)}, ("written", "F1_03")),
    "audio 6 channels": ({S3: seq(), A3: audio(channels=6)}, ("written", "F1_03")),
    "wav header lying about its length": ({S3: seq(), A3: lying_wav()}, ("written", "F1_03")),
}


def good_corpus(root):
    (root / "faces01.tgz").write_bytes(tgz({"faces/F1.obj": obj_bytes(TEMPLATE, FACES), "faces/F1/01.tar": seq(),
                                            "faces/F1/02.tar": seq(frames_around(TEMPLATE, T, seed=4))}))
    (root / "rest.tgz").write_bytes(tgz({"audio/F1_01_cut.wav": audio(), "audio/F1_02_cut.wav": audio()}))


def test_the_catalogue_is_large_enough():
    assert sum(1 for _, (_, e) in CASES.items() if e[0] != "written") >= 25


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input(case, tmp_path, capsys):
    members, expect = CASES[case]
    good_corpus(tmp_path)
    (tmp_path / "case.tgz").write_bytes(members if isinstance(members, bytes) else tgz(members))
    out = tmp_path / "out"
    code = main(["prepare", str(tmp_path / "case.tgz"), str(tmp_path / "faces01.tgz"), str(tmp_path / "rest.tgz"),
                 "-o", str(out), "--jobs", "1", "--quiet"])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "Traceback" not in printed.out + printed.err
    m = json.load(open(out / "manifest.json"))
    written = [s["key"] for s in m["samples"]]
    assert {"F1_01", "F1_02"} <= set(written), "the good corpus must still be prepared"
    assert m["counts"]["written"] + m["counts"]["skipped"] == m["counts"]["input_sequences"]
    if expect[0] == "written":
        s = next(s for s in m["samples"] if s["key"] == expect[1])
        assert s["frames"] == T and s["audio_samples"] == T * 640
        return
    if expect[0] == "skipped":
        _, key, reason, where = expect
        rec = next(r for r in m["skipped"] if r["key"] == key)
        assert rec["reason"] == reason and (where in rec["source"] or where in rec["message"]), rec
        lines = [ln for ln in printed.out.splitlines() if f"skipped {key}:" in ln]
    else:
        _, reason, where = expect
        recs = [r for r in m["rejected"] if r["reason"] == reason and where in r["source"]]
        assert recs, m["rejected"]
        lines = [ln for ln in printed.out.splitlines() if "not used" in ln and where in ln]
    assert len(lines) == 1 and reason in lines[0], printed.out  # one line, naming the file and the fault
    assert not any(p.name.startswith("fxh-") for p in tmp_path.parent.iterdir() if p.is_file())
