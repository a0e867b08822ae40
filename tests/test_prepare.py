"""prepare on real archives: order, exactness, accounting, archive vs folder, determinism."""

import glob
import hashlib
import io
import json
import os
import random
import re
import subprocess
import sys
import tarfile

import numpy as np
import pytest
from conftest import TINY, corpus_archives
from kit import (
    file_hashes,
    frames_around,
    noise_audio,
    obj_bytes,
    small_face,
    tar_bytes,
    vl_bytes,
    wav_bytes,
    write_tgz,
)

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.prepare.pipeline import PrepareOptions, prepare

OPTS = dict(progress=False, shard_bytes=3_000_000)


def manifest_core(folder: str) -> dict:
    """The manifest without what necessarily names the inputs as given."""
    with open(os.path.join(folder, "manifest.json")) as f:
        m = json.load(f)
    m.pop("provenance")
    m.pop("manifest_sha256")
    for r in m["skipped"]:
        r.pop("source"), r.pop("message")
    for s in m["subjects"].values():
        s.pop("template_source")
    m.pop("ignored")
    return m


# --- a hand-built corpus: every value known ------------------------------------------------------
def hand_corpus(root: str, frames: np.ndarray, template: np.ndarray, faces: np.ndarray, audio_s: float,
                shuffle_seed: int = 5) -> None:
    names = [f"01/frame_{i + 1:03d}.vl" for i in range(len(frames))]
    order = names[:]
    random.Random(shuffle_seed).shuffle(order)
    seq_tar = tar_bytes({n: vl_bytes(frames[i]) for i, n in enumerate(names)}, order=order)
    write_tgz(os.path.join(root, "faces01.tgz"),
              {"faces/F1/01.tar": seq_tar, "faces/F1.obj": obj_bytes(template, faces)})
    write_tgz(os.path.join(root, "rest.tgz"), {"audio/F1_01_cut.wav": wav_bytes(noise_audio(audio_s, 44100), 44100)})


def test_frames_in_number_order_and_values_exact(tmp_path):
    template, faces = small_face()
    frames = frames_around(template, 12)
    frames[:, 0, 0] = np.arange(12) * 10.0  # frame i is recognisable by vertex 0 (within the bound)
    hand_corpus(str(tmp_path), frames, template, faces, audio_s=12 / 25 + 0.01)
    out = str(tmp_path / "ds")
    prepare(sorted(glob.glob(str(tmp_path / "*.tgz"))), out, PrepareOptions(**OPTS))
    ds = PreparedDataset(out)
    s = ds["F1_01"]
    t64 = template.astype(np.float64)
    expected = ((frames.astype(np.float64) - t64.mean(0)) / (t64.max(0) - t64.min(0))).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(s.vertices), expected)
    np.testing.assert_allclose(ds.to_raw("F1", s.vertices)[:, 0, 0], np.arange(12) * 10.0, atol=1e-4)
    assert s.audio.shape == (12 * 640,)


@pytest.mark.parametrize("audio_s, allow, written", [(12 / 25 + 1.0, False, 0), (12 / 25 + 1.0, True, 1),
                                                      (12 / 25 - 0.15, False, 1)])
def test_misaligned_audio_is_skipped_unless_allowed(tmp_path, audio_s, allow, written):
    template, faces = small_face()
    hand_corpus(str(tmp_path), frames_around(template, 12), template, faces, audio_s)
    m = prepare(sorted(glob.glob(str(tmp_path / "*.tgz"))), str(tmp_path / "ds"),
                PrepareOptions(**OPTS, allow_misaligned=allow)).manifest
    assert m.counts.written == written
    if written:
        s = m.samples[0]
        n16 = s.audio_samples_original
        assert s.frames == min(12, n16 // 640) and s.audio_samples == s.frames * 640
        assert s.mismatch_s == pytest.approx(n16 / 16000 - 12 / 25, abs=1e-6)
    else:
        assert m.skipped[0].reason == "misaligned"


def test_written_plus_skipped_is_every_input_sequence(prepared):
    m = json.load(open(os.path.join(prepared, "manifest.json")))
    seqs = [f"{i:02d}" if i <= 40 else f"e{i - 40:02d}" for i in TINY.sentences]
    every = {f"{s}_{seq}" for s in TINY.subjects for seq in seqs}
    seen = {f"{r['subject']}_{r['sequence']}" for r in m["samples"] + m["skipped"]}
    assert seen == every
    assert m["counts"]["written"] + m["counts"]["skipped"] == m["counts"]["input_sequences"] == len(every)
    assert {(r["key"], r["reason"]) for r in m["skipped"]} == {("F3_42", "missing_scan"), ("F3_43", "missing_scan")}
    assert m["synthetic"] is True


def _extract(archive: str, dest: str) -> None:
    with tarfile.open(archive) as tf:
        tf.extractall(dest, filter="data")


def test_archives_folders_and_mixes_give_identical_bytes(tiny_corpus, prepared, tmp_path):
    archives = corpus_archives(tiny_corpus)
    # everything extracted (inner sequence tars kept), and for F1 the frames extracted too
    full = tmp_path / "BIWI"
    for a in archives:
        _extract(a, str(full))
    for seq_tar in glob.glob(str(full / "faces" / "F1" / "*.tar")):
        folder = seq_tar[:-4]
        os.makedirs(folder)
        with tarfile.open(seq_tar) as tf:
            for m in tf.getmembers():
                with open(os.path.join(folder, os.path.basename(m.name)), "wb") as f:
                    f.write(tf.extractfile(m).read())
        os.remove(seq_tar)
    out_folder = str(tmp_path / "from_folder")
    prepare([str(full)], out_folder, PrepareOptions(**OPTS))
    # a mix: faces01 extracted, the rest still archives, given in reverse order with --jobs 2
    mix = tmp_path / "mix"
    _extract(archives[0], str(mix))
    out_mix = str(tmp_path / "from_mix")
    prepare(list(reversed(archives[1:])) + [str(mix)], out_mix, PrepareOptions(**OPTS, jobs=2))
    reference = file_hashes(prepared)
    assert file_hashes(out_folder) == reference
    assert file_hashes(out_mix) == reference
    assert manifest_core(out_folder) == manifest_core(prepared) == manifest_core(out_mix)


def test_same_inputs_any_order_any_jobs_identical_files(tiny_corpus, prepared, tmp_path):
    out = str(tmp_path / "ds")
    prepare(list(reversed(corpus_archives(tiny_corpus))), out, PrepareOptions(**OPTS, jobs=2))
    assert file_hashes(out) == file_hashes(prepared)
    assert (open(os.path.join(out, "manifest.json"), "rb").read()
            == open(os.path.join(prepared, "manifest.json"), "rb").read())


def _independent_source(corpus: str) -> tuple[dict, dict]:
    """Read the synthetic archives with tarfile + numpy alone: raw frames per key, templates."""
    frames, templates = {}, {}
    for a in corpus_archives(corpus):
        with tarfile.open(a) as tf:
            for m in tf.getmembers():
                if m.name.endswith(".obj"):
                    text = tf.extractfile(m).read().decode()
                    templates[os.path.basename(m.name)[:-4]] = np.array(
                        [ln.split()[1:4] for ln in text.splitlines() if ln.startswith("v ")], np.float64)
                elif re.search(r"faces/\w+/e?\d+\.tar$", m.name):
                    subject, seq = m.name.split("/")[-2], m.name.split("/")[-1][:-4]
                    inner = tarfile.open(fileobj=io.BytesIO(tf.extractfile(m).read()))
                    got = {}
                    for f in inner.getmembers():
                        data = inner.extractfile(f).read()
                        n = int(re.search(r"frame_(\d+)", f.name)[1])
                        got[n] = np.frombuffer(data[4:], "<f4").reshape(-1, 3)
                    sentence = int(seq.lstrip("e")) + (40 if seq.startswith("e") else 0)
                    frames[f"{subject}_{sentence:02d}"] = np.stack([got[n] for n in sorted(got)])
    return frames, templates


def test_webdataset_reads_every_sample_equal_to_the_source(tiny_corpus, prepared):
    import webdataset as wds

    frames, templates = _independent_source(tiny_corpus)
    m = json.load(open(os.path.join(prepared, "manifest.json")))
    urls = [os.path.join(prepared, sh["name"]) for sh in m["shards"]]
    seen = set()
    for sample in wds.WebDataset(urls, shardshuffle=False, empty_check=False).decode():
        key = sample["__key__"]
        meta = sample["json"]
        t = meta["frames"]
        tmpl = templates[meta["subject"]]
        expected = ((frames[key][:t].astype(np.float64) - tmpl.mean(0))
                    / (tmpl.max(0) - tmpl.min(0))).astype(np.float32)
        np.testing.assert_array_equal(sample["vertices.npy"], expected)
        assert meta["audio_aligned"] == [0, t * 640] and sample["audio.npy"].dtype == np.float32
        assert (sample["audio.npy"].shape == (meta["audio_samples_original"],)
                and meta["audio_samples_original"] >= t * 640)
        seen.add(key)
    assert seen == {s["key"] for s in m["samples"]}


def test_the_whole_recording_is_kept_and_the_aligned_span_read_by_default(tiny_corpus, prepared):
    """Independently: each _cut.wav decoded with soundfile and resampled with soxr (VHQ) is the
    audio member, whole; the reader's ``audio`` is its first T·640 samples."""
    import soundfile as sf
    import soxr

    from fxh_data.dataset.reader import PreparedDataset

    ds = PreparedDataset(prepared)
    wavs = {}
    with tarfile.open(os.path.join(tiny_corpus, "rest.tgz")) as tf:
        for mem in tf.getmembers():
            if m := re.search(r"audio/(\w+?)_(e?\d+)_cut\.wav$", mem.name):
                sentence = int(m[2].lstrip("e")) + (40 if m[2].startswith("e") else 0)
                x, rate = sf.read(io.BytesIO(tf.extractfile(mem).read()), dtype="float64", always_2d=True)
                wavs[f"{m[1]}_{sentence:02d}"] = soxr.resample(x.mean(1), rate, 16000, quality="VHQ").astype(np.float32)
    for key in ds.keys():
        s = ds[key]
        np.testing.assert_array_equal(s.audio_full, wavs[key])
        np.testing.assert_array_equal(s.audio, wavs[key][:s.vertices.shape[0] * 640])
    assert any(len(ds[k].audio_full) > len(ds[k].audio) for k in ds.keys())  # audio longer than its scan: kept


@pytest.mark.parametrize("recipe", ["codetalker", "isotropic"])
def test_other_recipes_map_back_to_raw(tiny_corpus, tmp_path, recipe):
    frames, _ = _independent_source(tiny_corpus)
    out = str(tmp_path / "ds")
    prepare(corpus_archives(tiny_corpus), out, PrepareOptions(**OPTS, recipe=recipe))
    ds = PreparedDataset(out)
    for key in ds.keys():
        s = ds[key]
        assert (s.framestats is not None) == (recipe == "codetalker")
        raw = ds.to_raw(s.subject, s.vertices, s.framestats)
        src = frames[key][: len(raw)]
        assert np.abs(raw - src).max() <= 1e-6 * np.abs(src).max()


def test_float16_offsets_report_their_error(tiny_corpus, prepared, tmp_path):
    out = str(tmp_path / "ds16")
    m = prepare(corpus_archives(tiny_corpus), out, PrepareOptions(**OPTS, vertex_dtype="float16")).manifest
    full, half = PreparedDataset(prepared), PreparedDataset(out)
    worst = max(np.abs(half[k].vertices.astype(np.float64) - full[k].vertices).max() for k in full.keys())
    assert 0 < worst <= m.float16_max_error < 1e-3
    assert worst == pytest.approx(m.float16_max_error, rel=1e-6)
    assert sum(sh.size for sh in m.shards) < 0.6 * sum(os.path.getsize(os.path.join(prepared, n))
                                                              for n in os.listdir(prepared) if n.startswith("shard-"))


def test_another_command_on_a_finished_dataset_is_refused_without_force(tiny_corpus, prepared):
    from fxh_data.errors import DatasetError

    before = file_hashes(prepared)
    with pytest.raises(DatasetError, match=r"recipe 'isotropic' instead of 'faceXhubert'.*--force"):
        prepare(corpus_archives(tiny_corpus), prepared, PrepareOptions(**OPTS, recipe="isotropic"))
    assert file_hashes(prepared) == before


# --- whatever validate refuses, prepare does not write ------------------------------------------
def _table_corpus(root: str, rows: dict[str, tuple[np.ndarray, np.ndarray]], template: np.ndarray,
                  faces: np.ndarray) -> str:
    """A table corpus of one subject S1: ``rows`` sequence → ((T, V, 3) frames, (N,) float audio in
    [-1, 1] or beyond, written as a float WAV); returns the table's path."""
    import soundfile as sf

    os.makedirs(os.path.join(root, "seq"))
    with open(os.path.join(root, "template.obj"), "wb") as f:
        f.write(obj_bytes(template, faces))
    lines = ["subject,sequence,frames,audio,template,fps"]
    for seq, (frames, audio) in rows.items():
        np.save(os.path.join(root, "seq", f"{seq}.npy"), frames)
        sf.write(os.path.join(root, "seq", f"{seq}.wav"), audio.astype(np.float32), 16000, subtype="FLOAT")
        lines.append(f"S1,{seq},seq/{seq}.npy,seq/{seq}.wav,template.obj,25")
    table = os.path.join(root, "LIST.csv")
    with open(table, "w") as f:
        f.write("\n".join(lines) + "\n")
    return table


def _sequence(template: np.ndarray, seed: int, t: int = 10) -> tuple[np.ndarray, np.ndarray]:
    return frames_around(template, t, seed), noise_audio(t / 25, 16000, seed)


def test_a_row_validate_would_refuse_is_skipped_with_its_reason_the_rest_prepared(tmp_path):
    """Finite frames ×1e20 normalise far beyond validate's bound: that row is skipped (reason
    out_of_range, naming the bound), audio beyond full scale too; the others are written, and
    validate passes on the result."""
    from fxh_cli.data import main as data_main
    from fxh_data.dataset.validate import validate

    template, faces = small_face(seed=3)
    good, huge, loud = _sequence(template, 1), _sequence(template, 2), _sequence(template, 3)
    rows = {"good": good, "huge": (huge[0] * np.float32(1e20), huge[1]), "loud": (loud[0], loud[1] * 20)}
    table = _table_corpus(str(tmp_path / "corpus"), rows, template, faces)
    out = str(tmp_path / "ds")
    assert data_main(["prepare", "--from", "table", table, "-o", out, "--quiet", "--json"]) == 0
    m = json.load(open(os.path.join(out, "manifest.json")))
    assert [s["key"] for s in m["samples"]] == ["S1_S_good"]
    assert m["counts"] == {"input_sequences": 3, "written": 1, "skipped": 2}
    skipped = {s["key"]: (s["reason"], s["message"], s["source"]) for s in m["skipped"]}
    reason, message, source = skipped["S1_S_huge"]
    assert (reason, source) == ("out_of_range", "LIST.csv:3: frames seq/huge.npy")
    assert re.fullmatch(r"vertices\.npy: \|value\| up to [0-9.e+]+, beyond the normalised bound 10\.0; validate would "
                        r"refuse it, not written", message), message
    reason, message, source = skipped["S1_S_loud"]
    assert (reason, source) == ("out_of_range", "LIST.csv:4: audio seq/loud.wav")
    assert message.startswith("audio.npy: |sample| up to ") and "beyond the audio bound 4.0" in message
    rep = validate(out)
    assert rep.ok, rep.errors


def test_a_template_validate_would_refuse_is_rejected_before_any_sample(tmp_path):
    """A template whose normalised copy does not map back (codetalker: a surface of almost no
    area for its extent, so the normalised template overflows float32) is degenerate: its
    subject's rows are skipped, nothing is written that validate would refuse."""
    template, faces = small_face(seed=4)
    flat = template.copy()
    flat[:, 2] = 0.0  # a plane ...
    flat[:, 1] = 1e-140 * np.arange(len(flat))  # ... squeezed onto a line: √area ≈ 1e-68 mm for ±100 mm
    table = _table_corpus(str(tmp_path / "corpus"), {"a": _sequence(template, 1)}, flat, faces)
    m = prepare([table], str(tmp_path / "ds"), PrepareOptions(corpus="table", recipe="codetalker", **OPTS)).manifest
    assert m.counts.written == 0
    assert [(s.key, s.reason) for s in m.skipped] == [("S1_S_a", "degenerate_template")]
    assert "does not map back to its raw template" in m.skipped[0].message
    assert not os.path.exists(tmp_path / "ds")  # nothing written: nothing kept


HOSTILE = {  # sequence → how its frames (or template) are made from a face, the template, and a seed
    "huge": lambda t, s: (frames_around(t, 8, s) * np.float32(1e20), t),
    "tiny": lambda t, s: (frames_around(t, 8, s) * np.float32(1e-30), t),
    "constant": lambda t, s: (np.full((8,) + t.shape, 3.0, np.float32), t),
    "far": lambda t, s: (frames_around(t, 8, s) + np.float32(1e6), t),
    "huge_template": lambda t, s: (frames_around(t, 8, s), t * 1e20),
}


@pytest.mark.parametrize("recipe", ["faceXhubert", "codetalker"])
@pytest.mark.parametrize("vertex_dtype", ["float32", "float16"])
@pytest.mark.parametrize("hostile", sorted(HOSTILE))
def test_whatever_prepare_writes_validate_accepts(tmp_path, hostile, recipe, vertex_dtype):
    """For each hostile row beside a good one, under two recipes and both encodings: every
    sequence is written or skipped with a reason, and validate accepts whatever was written."""
    from fxh_data.dataset.validate import validate

    template, faces = small_face(seed=5)
    frames, used_template = HOSTILE[hostile](template, 7)
    rows = {"good": _sequence(used_template, 1) if hostile == "huge_template" else _sequence(template, 1),
            hostile: (frames, noise_audio(8 / 25, 16000, 7))}
    table = _table_corpus(str(tmp_path / "corpus"), rows, used_template, faces)
    out = str(tmp_path / "ds")
    m = prepare([table], out, PrepareOptions(corpus="table", recipe=recipe, vertex_dtype=vertex_dtype,
                                             **OPTS)).manifest
    assert m.counts.input_sequences == 2 == m.counts.written + m.counts.skipped
    assert all(s.reason in ("out_of_range", "non_finite", "degenerate_template") for s in m.skipped)
    if m.counts.written:
        rep = validate(out)
        assert rep.ok, (m.skipped, rep.errors)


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


@pytest.mark.slow
def test_peak_memory_does_not_grow_with_the_corpus(tmp_path):
    from fxh_data.prepare.synth import SynthOptions, synth

    peaks = []
    for n, sentences in ((1, (1, 41)), (3, (1, 2, 3, 41, 42, 43))):
        corpus = str(tmp_path / f"c{n}")
        synth(corpus, SynthOptions(subjects=("F2", "M3"), sentences=sentences, seconds=1.0), progress=False)
        code = ("import resource, sys; from fxh_cli.data import main; main(sys.argv[1:]); "
                "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)")
        r = subprocess.run([sys.executable, "-c", code, "prepare", *corpus_archives(corpus), "-o", corpus + "-out",
                            "--jobs", "1", "--quiet"], capture_output=True, text=True, check=True)
        peaks.append(int(r.stdout.strip().splitlines()[-1]))
    assert peaks[1] < 1.15 * peaks[0], f"peak RSS {peaks[0]} KiB for 4 sequences, {peaks[1]} KiB for 12"
