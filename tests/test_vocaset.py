"""VOCASET as distributed → shards at 30 fps, and the model at 30 fps on 5023 vertices."""

import json
import math
import os
import pickle

import numpy as np
import pytest
import soxr
from kit import FLAME_VERTICES, wav_bytes, write_vocaset

from fxh_cli.data import main as data_main
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.validate import validate
from fxh_data.prepare.pipeline import PrepareOptions, prepare

TRAIN, VAL, TEST = "FaceTalk_170728_03272_TA", "FaceTalk_170811_03275_TA", "FaceTalk_170809_00138_TA"
# (subject, sentence) → (frames at 60 fps, audio seconds): odd counts, audio a little long or short
SEQUENCES = {(TRAIN, "sentence01"): (60, 1.0), (TRAIN, "sentence21"): (61, 1.03),
             (VAL, "sentence02"): (40, 0.66), (VAL, "sentence22"): (50, 0.85), (TEST, "sentence23"): (45, 0.74)}


@pytest.fixture(scope="module")
def voca(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("vocaset"))
    pcm = (np.sin(np.arange(22000) / 9.0) * 9000).astype(np.int16)
    data = write_vocaset(
        folder, SEQUENCES,
        extra_index={TRAIN: {"sentence05": {1: 10**6, 2: 0}, "sentence99": {1: 0}, "sentence06": 7},  # row out
                     "FaceTalk_170731_00024_TA": [1, 2]},  # of range; a bad name; not dicts of frames / sequences
        extra_audio={TRAIN: {"sentence05": {"audio": pcm, "sample_rate": 22000},
                             "sentence40": {"audio": pcm, "sample_rate": 22000}}})  # 40: audio without scans
    out = os.path.join(str(tmp_path_factory.mktemp("prepared")), "ds")
    manifest = prepare([folder], out, PrepareOptions(corpus="vocaset", progress=False, jobs=2)).manifest
    return folder, data, out, manifest


def _expected(data, subject, seq):
    """Independent: rows in frame order, every 2nd from the first, faceXhubert by the template;
    audio int16 → float → soxr VHQ to 16 kHz; T = min(scan frames, floor(samples·30/16000))."""
    frames = data["index"][subject][seq]
    rows = [frames[n] for n in sorted(frames)]
    scan = data["verts"][rows][::2].astype(np.float64)
    rec = data["audio"][subject][seq]
    audio = soxr.resample(rec["audio"].astype(np.float64) / 32768, rec["sample_rate"], 16000, quality="VHQ")
    t = min(len(scan), len(audio) * 30 // 16000)
    tmpl = data["templates"][subject]
    norm = ((scan[:t] - tmpl.mean(0)) / (tmpl.max(0) - tmpl.min(0))).astype(np.float32)
    return norm, audio[: t * 16000 // 30].astype(np.float32)


def test_sequences_are_read_through_the_index_at_30_fps(voca):
    folder, data, out, m = voca
    assert (m.fps, m.source_fps, m.alignment["frame_step"]) == (30, 60, 2)
    assert math.isclose(m.samples_per_frame, 16000 / 30) and m.vertices == FLAME_VERTICES
    ds = PreparedDataset(out)
    assert sorted(ds.keys()) == sorted(f"{s}_{q[-2:]}" for s, q in SEQUENCES)
    for subject, seq in SEQUENCES:
        s = ds[f"{subject}_{seq[-2:]}"]
        verts, audio = _expected(data, subject, seq)
        assert s.vertices.shape == verts.shape and np.array_equal(np.asarray(s.vertices), verts)
        np.testing.assert_allclose(np.asarray(s.audio), audio, atol=1e-6)
        assert len(s.audio) == len(verts) * 16000 // 30
    assert ds.faces.shape == (FLAME_VERTICES - 2, 3) and np.array_equal(ds.faces, data["faces"])


def test_every_input_is_accounted_for(voca):
    _, _, _, m = voca
    assert m.counts.to_json() == {"input_sequences": 8, "written": 5, "skipped": 3}
    skipped = {s.key: s.reason for s in m.skipped}
    assert skipped == {f"{TRAIN}_05": "unreadable", f"{TRAIN}_06": "unreadable", f"{TRAIN}_40": "missing_scan"}
    assert "row 1000000 is outside" in next(s.message for s in m.skipped if s.key == f"{TRAIN}_05")
    assert any(r.reason == "unknown_name" and "sentence99" in r.source for r in m.rejected)
    assert any(r.source.endswith("[FaceTalk_170731_00024_TA]") and "expected a dict of sequences" in r.message
               for r in m.rejected)
    inputs = {i.path.rsplit("/", 1)[-1] for i in m.provenance.inputs}
    assert {"data_verts.npy", "subj_seq_to_idx.pkl", "raw_audio_fixed.pkl", "templates.pkl",
            "FLAME_sample.ply"} <= inputs


def test_vocaset_split_preset(voca):
    _, _, out, m = voca
    # VOCA's split: train subjects × 1–40, val and test subjects × 21–40; BIWI's presets do not apply
    assert m.default_split == "vocaset" and set(m.splits) == {"vocaset"}
    assert m.splits["vocaset"] == {"train": [f"{TRAIN}_01", f"{TRAIN}_21"], "val": [f"{VAL}_22"],
                                      "test": [f"{TEST}_23"]}
    rep = validate(out)
    assert rep.ok, rep.errors


def test_faceformer_layout_of_vocaset_at_60_fps_gives_the_same_samples(voca, tmp_path):
    """FaceFormer's process_voca_data.py output (60 fps .npy, wav at 22 kHz) imported with
    --source-fps 60 --fps 30 equals the direct import."""
    folder, data, out, _ = voca
    ff = tmp_path / "ff"
    (ff / "wav").mkdir(parents=True)
    (ff / "vertices_npy").mkdir()
    for subject, seq in SEQUENCES:
        frames = data["index"][subject][seq]
        np.save(ff / "vertices_npy" / f"{subject}_{seq}.npy",
                data["verts"][[frames[n] for n in sorted(frames)]].reshape(len(frames), -1))
        rec = data["audio"][subject][seq]
        (ff / "wav" / f"{subject}_{seq}.wav").write_bytes(wav_bytes(rec["audio"], rec["sample_rate"]))
    with open(ff / "templates.pkl", "wb") as f:
        pickle.dump(data["templates"], f, protocol=2)
    (ff / "templates").mkdir()
    os.link(os.path.join(folder, "templates", "FLAME_sample.ply"), ff / "templates" / "FLAME_sample.ply")
    out2 = str(tmp_path / "ds")
    assert data_main(["prepare", "--from", "faceformer", str(ff), "--source-fps", "60", "--fps", "30",
                      "-o", out2, "--quiet", "--json"]) == 0
    a, b = PreparedDataset(out), PreparedDataset(out2)
    assert a.keys() == b.keys() and b.manifest.fps == 30
    for k in a.keys():
        assert np.array_equal(np.asarray(a[k].vertices), np.asarray(b[k].vertices))
        np.testing.assert_allclose(np.asarray(a[k].audio), np.asarray(b[k].audio), atol=1e-4)  # via 16-bit wav


def test_fps_that_does_not_divide_the_source_is_one_line(voca, tmp_path, capsys):
    folder = voca[0]
    assert data_main(["prepare", "--from", "vocaset", folder, "--fps", "25", "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--fps 25 does not divide the source rate 60" in err


def test_an_index_pickle_with_code_is_refused(tmp_path, capsys):
    class Evil:
        def __reduce__(self):
            return (os.system, ("touch " + str(tmp_path / "pwned"),))

    folder = tmp_path / "voca"
    write_vocaset(str(folder), {(TRAIN, "sentence01"): (20, 0.34)})
    with open(folder / "subj_seq_to_idx.pkl", "wb") as f:
        pickle.dump({TRAIN: {"sentence01": Evil()}}, f)
    code = data_main(["prepare", "--from", "vocaset", str(folder), "-o", str(tmp_path / "out"), "--quiet", "--json"])
    assert code == 1 and not (tmp_path / "pwned").exists()
    printed = capsys.readouterr()
    assert "no sequence could be written" in printed.err and not (tmp_path / "out").exists()
    m = json.loads(printed.out)  # the report, on stdout: a run that wrote nothing keeps no folder
    assert any("refused global" in r["message"] and r["source"].endswith("subj_seq_to_idx.pkl") for r in m["rejected"])


def test_model_trains_predicts_and_evaluates_at_30_fps(voca, tmp_path):
    pytest.importorskip("transformers")
    from fxh_model.checkpoint import load_run
    from fxh_model.evaluation.evaluate import evaluate
    from fxh_model.inference.predict import predict_file
    from fxh_model.training.trainer import TrainOptions, train

    _, _, out, _ = voca
    run = str(tmp_path / "run")
    train(out, run, TrainOptions(encoder="tiny", epochs=1, lr=1e-3, freeze="conv", progress=False))
    model, cfg, _ = load_run(run)
    assert model.cfg.output_fps == 30 and model.cfg.n_vertices == FLAME_VERTICES
    ds = PreparedDataset(out)
    wav = tmp_path / "speech.wav"
    wav.write_bytes(wav_bytes(np.sin(np.arange(16000 * 7 // 10) / 5.0) * 0.3, 16000))  # 0.7 s: 21 frames
    r = predict_file(model, str(wav), str(tmp_path / "pred.npy"), ds.template(TRAIN), ds.stats(TRAIN), 0, 0)
    assert r["frames"] == 21 and np.load(r["npy"]).shape == (21, FLAME_VERTICES, 3)
    res = evaluate(model, ds, "test", surface=False, progress=False)
    assert res["fps"] == 30 and res["regions"] is None
    assert "mve" in res["results"]["model"] and "lve" not in res["results"]["model"]
    lips, upper = np.arange(0, 100), np.arange(100, 300)
    res = evaluate(model, ds, "test", surface=False, progress=False, regions=(lips, upper))
    assert res["regions"] == "given" and res["results"]["template"]["lve"] > 0


def test_export_loads_like_faceformers_vocaset_loader(voca, tmp_path):
    """FaceFormer vocaset/data_loader.py: walk wav/, subject = name before '_sentence', sentence =
    the two digits before '.', train subjects × 1–40, val and test subjects × 21–40."""
    from fxh_data.io.safe_pickle import load_restricted
    from fxh_data.prepare.splits import VOCASET_SUBJECTS

    _, _, out, _ = voca
    exp = tmp_path / "ff"
    assert data_main(["export", out, "-o", str(exp), "--quiet"]) == 0
    templates = load_restricted((exp / "templates.pkl").read_bytes(), "templates.pkl")
    counts = {"train": 0, "val": 0, "test": 0}
    for f in sorted(os.listdir(exp / "wav")):
        subject, sentence = f.split("_sentence")[0], int(f.split(".")[0][-2:])
        verts = np.load(exp / "vertices_npy" / f.replace("wav", "npy"))
        assert verts.shape[1] == 3 * FLAME_VERTICES and templates[subject].shape == (FLAME_VERTICES, 3)
        for split, lo in (("train", 0), ("val", 20), ("test", 20)):
            counts[split] += subject in VOCASET_SUBJECTS[split] and lo < sentence <= 40
    assert counts == {"train": 2, "val": 1, "test": 1}


def test_one_job_and_two_give_identical_shards(voca, tmp_path):
    folder, _, out, _ = voca
    one = str(tmp_path / "one")
    prepare([folder], one, PrepareOptions(corpus="vocaset", progress=False, jobs=1))
    names = sorted(n for n in os.listdir(out) if n.startswith("shard-") or n == "templates.npz")
    assert names == sorted(n for n in os.listdir(one) if n.startswith("shard-") or n == "templates.npz")
    for n in names:
        with open(os.path.join(out, n), "rb") as a, open(os.path.join(one, n), "rb") as b:
            assert a.read() == b.read(), n


def test_inputs_are_never_modified(voca, tmp_path):
    import hashlib

    folder, _, _, _ = voca

    def tree():
        return {os.path.relpath(os.path.join(r, n), folder): (hashlib.sha256(open(os.path.join(r, n), "rb").read())
                .hexdigest(), os.stat(os.path.join(r, n)).st_mtime_ns) for r, _, fs in os.walk(folder) for n in fs}

    before = tree()
    assert data_main(["prepare", "--from", "vocaset", folder, "-o", str(tmp_path / "again"), "--quiet", "--json"]) == 0
    assert tree() == before
