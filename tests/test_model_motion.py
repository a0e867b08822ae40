"""The reference model on a weights dataset (ARKit-52): fxh-train's output layer is one output a
channel, fxh-predict writes (T, 52) weights and their names, fxh-eval scores them per channel,
matching columns by name, and through a rig; a vertex run is what it was."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from kit import noise_audio, wav_bytes  # noqa: E402
from model_kit import one_torch_thread  # noqa: E402

from fxh_cli.evaluate import main as eval_main  # noqa: E402
from fxh_cli.predict import main as predict_main  # noqa: E402
from fxh_cli.train import main as train_main  # noqa: E402
from fxh_data.assets import SPEECH_WAV  # noqa: E402
from fxh_data.dataset.reader import PreparedDataset  # noqa: E402
from fxh_data.errors import DatasetError, UsageError  # noqa: E402
from fxh_data.motion.channels import ARKIT52  # noqa: E402
from fxh_data.motion.representation import Representation  # noqa: E402
from fxh_data.prepare.pipeline import PrepareOptions, prepare  # noqa: E402
from fxh_model.checkpoint import load_checkpoint, read_run_config  # noqa: E402
from fxh_model.evaluation.channels import RigDecoding, prediction_view, rig_decoding  # noqa: E402
from fxh_model.inference.files import channels_file, read_channels  # noqa: E402

ARKIT = Representation.weights_of(ARKIT52, "arkit52", (0.0, 1.0))
# model_kit.TINY_ARGS but the table's given split: a frozen tiny encoder, a 16-unit GRU, on the CPU
TINY = ["--encoder", "tiny", "--lr", "1e-3", "--freeze", "all", "--gru-hidden", "16", "--device", "cpu", "--quiet"]

_threads = pytest.fixture(scope="module", autouse=True)(one_torch_thread)


SEQUENCES = {"a": ("train", 20), "b": ("train", 24), "c": ("val", 18), "d": ("test", 22), "e": ("test", 16)}
FPS = 25


@pytest.fixture(scope="module")
def weights_dataset(tmp_path_factory) -> str:
    """A table of ARKit-52 .npy weights (synthetic: random numbers in [0, 1]) of one subject, with
    audio (kit.noise_audio) and a given split, prepared; sequence b's columns are in another order
    (its names a JSON list), the others' in Live Link order."""
    root = tmp_path_factory.mktemp("arkit")
    corpus = root / "corpus"
    corpus.mkdir()
    (corpus / "names.txt").write_text("\n".join(ARKIT52) + "\n")
    order = np.random.default_rng(9).permutation(52)
    (corpus / "shuffled.json").write_text(json.dumps([ARKIT52[i] for i in order]))
    lines = ["subject,sequence,motion,channels,audio,fps,split"]
    for i, (seq, (split, frames)) in enumerate(SEQUENCES.items()):
        w = np.random.default_rng(i).uniform(0, 1, (frames, 52)).astype(np.float32)
        np.save(corpus / f"{seq}.npy", w[:, order] if seq == "b" else w)
        (corpus / f"{seq}.wav").write_bytes(wav_bytes(noise_audio(frames / FPS, 16000, seed=i), 16000))
        lines.append(f"S1,{seq},{seq}.npy,{'shuffled.json' if seq == 'b' else 'names.txt'},{seq}.wav,{FPS},{split}")
    (corpus / "LIST.csv").write_text("\n".join(lines) + "\n")
    out = str(root / "ds")
    prepare([str(corpus / "LIST.csv")], out, PrepareOptions(corpus="table", progress=False))
    return out


def _prediction(folder, name: str, weights: np.ndarray, names) -> str:
    """``<name>.npy`` of (T, C) ``weights`` and its channel sidecar naming ``names`` (``None``: none)."""
    path = os.path.join(str(folder), name + ".npy")
    np.save(path, weights)
    if names is not None:
        with open(channels_file(path), "w") as f:
            json.dump({"channels": list(names)}, f)
    return path


def test_a_prediction_in_another_column_order_is_read_in_the_datasets(tmp_path):
    weights = np.random.default_rng(0).random((7, 52), dtype=np.float32)
    order = np.random.default_rng(1).permutation(52)
    given = _prediction(tmp_path, "a", weights, ARKIT52)
    shuffled = _prediction(tmp_path, "b", weights[:, order], [ARKIT52[i].lower() for i in order])  # case aside
    assert read_channels(shuffled) == tuple(ARKIT52[i].lower() for i in order)
    assert np.array_equal(prediction_view(given, ARKIT), weights)
    assert np.array_equal(prediction_view(shuffled, ARKIT), weights)


def test_a_prediction_whose_names_are_not_the_datasets_is_one_line(tmp_path):
    weights = np.zeros((3, 52), np.float32)
    unknown = _prediction(tmp_path, "u", weights, ("Smile", *ARKIT52[1:]))
    with pytest.raises(DatasetError, match=r"^.*u\.channels\.json: channel 'Smile' is not in the arkit52 set$"):
        prediction_view(unknown, ARKIT)
    missing = _prediction(tmp_path, "m", weights[:, :51], ARKIT52[:51])
    with pytest.raises(DatasetError, match=r"m\.channels\.json: channel 'TongueOut' of the arkit52 set is missing$"):
        prediction_view(missing, ARKIT)
    twice = _prediction(tmp_path, "t", weights, (*ARKIT52[:51], "EyeBlinkLeft"))
    with pytest.raises(DatasetError, match=r"channel 'EyeBlinkLeft' is given twice \(columns 1 and 52\)$"):
        prediction_view(twice, ARKIT)
    unnamed = _prediction(tmp_path, "n", weights, None)
    with pytest.raises(DatasetError, match=r"n\.npy: no channel names beside it: .*n\.channels\.json"):
        prediction_view(unnamed, ARKIT)
    narrow = _prediction(tmp_path, "w", weights[:, :50], ARKIT52)
    with pytest.raises(DatasetError, match=r"w\.npy: shape \(3, 50\) is not \(T, 52\)"):
        prediction_view(narrow, ARKIT)


@pytest.mark.parametrize("sidecar", [b"[1, 2]", b"{\"channels\": []}", b"{\"channels\": [\"A\", 3]}", b"\xff\xfe",
                                     b"{\"channels\": \"" + b"A" * (1 << 20) + b"\"}"])
def test_a_hostile_sidecar_is_one_line(tmp_path, sidecar):
    path = _prediction(tmp_path, "h", np.zeros((2, 52), np.float32), None)
    with open(channels_file(path), "wb") as f:
        f.write(sidecar)
    with pytest.raises(DatasetError, match=r"h\.channels\.json: (not a channel sidecar|more than 1048576 bytes)"):
        read_channels(path)


def test_a_sidecar_that_is_a_fifo_is_refused_unopened(tmp_path):
    path = _prediction(tmp_path, "f", np.zeros((2, 52), np.float32), None)
    os.mkfifo(channels_file(path))
    with pytest.raises(DatasetError, match=r"f\.channels\.json: .*; a channel sidecar is a JSON file$"):
        read_channels(path)  # a reader that opened it would block here


def _rig_file(path: str, names=ARKIT52, vertices: int = 12, seed: int = 0) -> str:
    """A synthetic Audio2Face-3D blendshape .npz (poseNames, neutral, one delta per name)."""
    rng = np.random.default_rng(seed)
    poses = {n: rng.normal(0, 0.01, (vertices, 3)).astype(np.float32) for n in names}
    np.savez(path, poseNames=np.array(["neutral", *names]), neutral=rng.normal(0, 0.1, (vertices, 3)), **poses)
    return path


def test_a_rig_goes_with_weights_and_regions_index_its_topology(tmp_path):
    from fxh_data.motion.rig import load_rig

    rig = load_rig(_rig_file(str(tmp_path / "rig.npz")))
    with pytest.raises(UsageError, match=r"^--rig decodes blendshape weights; this dataset holds vertices: 40 of"):
        rig_decoding(Representation.vertices_of(40), rig, None)
    with pytest.raises(UsageError, match=r"^--rig decodes blendshape weights; this dataset holds parameters: FLAME"):
        rig_decoding(Representation.flame("2023", 10), rig, None)
    with pytest.raises(UsageError, match=r"^--regions: a weights or parameters dataset has no vertices"):
        rig_decoding(ARKIT, None, (np.arange(2), np.arange(3)))
    with pytest.raises(DatasetError, match=r"^region vertex index 12 is beyond the rig's 12 vertices"):
        rig_decoding(ARKIT, rig, (np.array([1, 12]), np.arange(3)))
    shuffled = tuple(reversed(ARKIT52))
    decoding = rig_decoding(Representation.weights_of(shuffled, "arkit52", None), rig, None)
    assert isinstance(decoding, RigDecoding) and decoding.rig.names == shuffled
    assert rig_decoding(Representation.vertices_of(40), None, (np.arange(2), np.arange(3))) is None


@pytest.fixture(scope="module")
def weights_run(weights_dataset, tmp_path_factory) -> str:
    """One epoch of the tiny model on the ARKit-52 weights dataset, through fxh-train."""
    run = str(tmp_path_factory.mktemp("run") / "run")
    assert train_main([weights_dataset, "-o", run, *TINY, "--epochs", "1"]) == 0
    return run


def test_one_epoch_on_weights_has_an_output_per_channel_and_records_them(weights_dataset, weights_run):
    weights = load_checkpoint(weights_run)[0]
    assert tuple(weights["fc.weight"].shape) == (52, 16) and tuple(weights["fc.bias"].shape) == (52,)
    config = read_run_config(weights_run)
    motion = PreparedDataset(weights_dataset).manifest.motion
    assert config["model"]["motion"] == config["dataset"]["representation"] == motion.to_json()
    assert config["model"]["motion"]["channels"] == list(ARKIT52)
    row = json.loads(open(os.path.join(weights_run, "metrics.jsonl")).readline())
    assert sorted(row["val_channel_mae"]) == sorted(ARKIT52)  # a JSON object, its keys sorted
    assert row["val_mae"] == pytest.approx(np.mean(list(row["val_channel_mae"].values())), rel=1e-12)
    assert open(os.path.join(weights_run, "metrics.csv")).readline().strip() == \
        "epoch,train_loss,val_loss,seconds,lr,val_mae"


def test_predict_writes_weights_with_their_names_offline_and_streamed(weights_dataset, weights_run, tmp_path, capsys):
    out = str(tmp_path / "speech.npy")
    assert predict_main([weights_run, SPEECH_WAV, "-o", out, "--device", "cpu", "--quiet"]) == 0
    line = capsys.readouterr().out
    assert f"52 weights a frame (names in {channels_file(out)})" in line
    weights = np.load(out)
    assert weights.dtype == np.float32 and weights.ndim == 2 and weights.shape[1] == 52 and len(weights) > 1
    motion = PreparedDataset(weights_dataset).manifest.motion
    assert json.load(open(channels_file(out))) == motion.to_json()
    assert read_channels(out) == ARKIT52 == motion.channels  # the dataset's order
    streamed = str(tmp_path / "streamed.npy")
    assert predict_main([weights_run, SPEECH_WAV, "-o", streamed, "--stream", "--device", "cpu", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["channels_file"] == channels_file(streamed) and r["motion"] == motion.to_json()
    assert np.load(streamed).shape == weights.shape and read_channels(streamed) == ARKIT52
    # a second run neither replaces the weights nor their names without --force
    assert predict_main([weights_run, SPEECH_WAV, "-o", str(tmp_path / "other.npy"), "--device", "cpu",
                         "--quiet", "--frames", "obj"]) == 2
    assert "--frames obj writes meshes, and this model predicts 52 channels" in capsys.readouterr().err
    os.remove(out)
    assert predict_main([weights_run, SPEECH_WAV, "-o", out, "--device", "cpu", "--quiet"]) == 2
    assert f"{channels_file(out)}: exists; fxh does not overwrite files unless --force" in capsys.readouterr().err


def _split_predictions(ds: PreparedDataset, folder, split: str, seed: int, order=None) -> dict[str, np.ndarray]:
    """A folder of random (T, 52) predictions of the split's samples, fxh-named, each with its
    sidecar; ``order``: the columns (and names) permuted so. Returns key → the weights in ARKit order."""
    folder.mkdir()
    rng, order = np.random.default_rng(seed), np.arange(52) if order is None else order
    preds = {}
    for key in ds.split(split):
        preds[key] = rng.uniform(0, 1, (ds.record(key).frames, 52)).astype(np.float32)
        _prediction(folder, key, preds[key][:, order], [ARKIT52[i] for i in order])
    return preds


def test_eval_scores_each_channel_as_numpy_does_and_by_name(weights_dataset, tmp_path, capsys):
    ds = PreparedDataset(weights_dataset)
    preds = _split_predictions(ds, tmp_path / "mine", "test", seed=3)
    _split_predictions(ds, tmp_path / "shuffled", "test", seed=3, order=np.random.default_rng(5).permutation(52))
    assert eval_main(["--predictions", str(tmp_path / "mine"), str(tmp_path / "shuffled"), weights_dataset,
                      "--split", "test", "--json", "--quiet"]) == 0
    r = json.loads(capsys.readouterr().out)
    keys = ds.split("test")
    error = np.concatenate([np.asarray(preds[k], np.float64) - np.asarray(ds[k].motion, np.float64) for k in keys])
    mae, rms = np.abs(error).mean(0), np.sqrt((error ** 2).mean(0))
    assert r["channels"] == list(ARKIT52) and r["frames"] == len(error) == sum(ds.record(k).frames for k in keys)
    for name in ("mine", "shuffled"):  # the reordered file scores the same, exactly
        assert r["per_channel"][name] == {c: {"mae": float(mae[i]), "rms": float(rms[i])}
                                          for i, c in enumerate(ARKIT52)}
        assert r["results"][name] == {"mae": float(np.abs(error).mean()), "rmse": float(np.sqrt((error ** 2).mean()))}
    train = np.concatenate([ds[k].motion for k in ds.split("train")]).astype(np.float64)
    mean = (train.sum(0) / len(train)).astype(np.float32)
    gt = np.concatenate([ds[k].motion for k in keys]).astype(np.float64)
    assert r["per_channel"]["template"]["JawOpen"]["mae"] == float(np.abs(gt).mean(0)[ARKIT52.index("JawOpen")])
    assert r["results"]["mean_offset"]["mae"] == float(np.abs(mean.astype(np.float64) - gt).mean())
    assert eval_main(["--predictions", str(tmp_path / "mine"), weights_dataset, "--split", "test", "--quiet"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[2].split() == ["MAE", "RMSE"] and table[3].split()[0] == "mine"
    assert table[6].split() == ["per", "channel", "mine", "MAE", "mine", "RMS", "template", "MAE", "template", "RMS",
                                "mean_offse", "MAE", "mean_offse", "RMS"]
    assert table[7].split()[:3] == ["EyeBlinkLeft", f"{mae[0]:.4g}", f"{rms[0]:.4g}"] and len(table) == 7 + 52


def test_eval_of_a_file_missing_a_channel_is_one_line(weights_dataset, tmp_path, capsys):
    ds = PreparedDataset(weights_dataset)
    _split_predictions(ds, tmp_path / "p", "test", seed=1)
    first = os.path.join(str(tmp_path / "p"), ds.split("test")[0] + ".npy")
    np.save(first, np.load(first)[:, 1:])
    with open(channels_file(first), "w") as f:
        json.dump({"channels": ARKIT52[1:]}, f)
    assert eval_main(["--predictions", str(tmp_path / "p"), weights_dataset, "--split", "test", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"fxh-eval: error: {channels_file(first)}: channel 'EyeBlinkLeft' of the arkit52 set is missing")


def test_eval_of_the_trained_run_with_a_rig_adds_the_vertex_metrics(weights_dataset, weights_run, tmp_path, capsys):
    from fxh_data.motion.rig import load_rig
    from fxh_model.evaluation import metrics

    rig_path = _rig_file(str(tmp_path / "rig.npz"), names=ARKIT52[::-1])  # the rig in its own order
    regions = tmp_path / "regions"
    regions.mkdir()
    (regions / "lve.txt").write_text("0\n3\n5\n")
    (regions / "fdd.txt").write_text("7\n8\n")
    assert eval_main([weights_run, weights_dataset, "--split", "test", "--rig", rig_path, "--regions", str(regions),
                      "--json", "--quiet", "--device", "cpu"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert set(r["results"]) == {"model", "template", "mean_offset"}
    assert set(r["results"]["model"]) == {"mae", "rmse", "mve", "lve", "fdd"}
    rig = load_rig(rig_path).ordered(ARKIT52)
    ds = PreparedDataset(weights_dataset)
    keys = ds.split("test")
    zeros = [rig.decode(np.zeros_like(ds[k].motion)) for k in keys]
    truth = [rig.decode(ds[k].motion) for k in keys]
    frames = np.array([len(t) for t in truth], np.float64)
    mve = [float(metrics.vertex_errors(z, t).mean()) for z, t in zip(zeros, truth, strict=True)]
    lve = [float(metrics.lve_per_frame(z, t, np.array([0, 3, 5])).mean()) for z, t in zip(zeros, truth, strict=True)]
    assert r["results"]["template"]["mve"] == pytest.approx(float((np.array(mve) * frames).sum() / frames.sum()),
                                                            rel=1e-12)
    assert r["results"]["template"]["lve"] == pytest.approx(float((np.array(lve) * frames).sum() / frames.sum()),
                                                            rel=1e-12)
    assert r["decoded"]["sha256"] == rig.sha256 and r["decoded"]["regions"] == {"lve_vertices": 3, "fdd_vertices": 2}


def test_training_with_a_rig_reports_the_validation_vertex_error(weights_dataset, tmp_path, capsys):
    rig_path = _rig_file(str(tmp_path / "rig.npz"))
    run = str(tmp_path / "run")
    assert train_main([weights_dataset, "-o", run, *TINY, "--epochs", "1", "--rig", rig_path]) == 0
    assert ", val MVE through the rig " in capsys.readouterr().out
    row = json.loads(open(os.path.join(run, "metrics.jsonl")).readline())
    assert row["val_mve"] > 0 and "val_lve" not in row


def test_a_vertex_run_records_what_it_did_before(prepared, tmp_path):
    """The run config and metrics of a vertex dataset have no field of the channel models (the
    weights, config, metrics and predictions of a vertex run are byte-identical to the code's before
    them: the report's check)."""
    run = str(tmp_path / "run")
    assert train_main([prepared, "-o", run, *TINY, "--preset", "codetalker", "--epochs", "1"]) == 0
    config = read_run_config(run)
    assert "motion" not in config["model"] and "representation" not in config["dataset"]
    assert open(os.path.join(run, "metrics.csv")).readline().strip() == "epoch,train_loss,val_loss,seconds,lr"
    assert "val_mae" not in json.loads(open(os.path.join(run, "metrics.jsonl")).readline())
