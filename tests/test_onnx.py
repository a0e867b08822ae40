"""The ONNX export (fxh_model.export.onnx, fxh-predict --export-onnx), its model card
(fxh_model.export.card) and the export run on onnxruntime (fxh_model.inference.onnx): the graph equals
the torch pass for both alignments at any length, fxh-predict runs a .onnx as it runs the run it came
from, the card records what it says and refuses files that are not the ones exported."""

import hashlib
import json
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")
ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from kit import noise_audio, one_line, wav_bytes  # noqa: E402
from model_kit import V, one_torch_thread, random_decoder_model  # noqa: E402

from fxh_cli.predict import main as predict_main  # noqa: E402
from fxh_data.dataset.reader import PreparedDataset  # noqa: E402
from fxh_model.checkpoint import read_run_config  # noqa: E402
from fxh_model.export.card import ModelCard, read_card  # noqa: E402
from fxh_model.export.onnx import INPUTS, OPSET, write_graph  # noqa: E402
from fxh_model.inference.stream import Moments  # noqa: E402
from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig  # noqa: E402

TOLERANCE = 1e-5  # max abs, normalised units
# fxh-predict's raw-unit files (BIWI mm, ~100 mm at 23,370 vertices, a normalised unit ~180 mm): 1e-5 beyond
# float32's two roundings at the value (the normalised sum and the denormalised), 2 ulps = 1.5e-5 mm at 100 mm
RAW = {"atol": 1e-5, "rtol": 2.5e-7}

one_thread = pytest.fixture(scope="module", autouse=True)(one_torch_thread)


def torch_pass(model, audio, moments, frames, skip, emit, subject, emotion, template, state):
    """What StreamingPredictor's torch path computes for one group."""
    x = torch.from_numpy(moments.standardise(audio))[None]
    with torch.no_grad():
        feats = model.features(x, frames)[:, skip:skip + emit]
        vertices, state = model.decode(feats, subject, emotion, template, state)
    return vertices.numpy(), state.numpy()


def graph_deviation(model, path, views, seed=0):
    """Max abs deviation of the graph at ``path`` from the torch pass over ``views`` ((frames, samples,
    skip, emit) each, random audio, conditioning, template and state)."""
    session = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for frames, samples, skip, emit in views:
        audio = (0.1 * rng.normal(size=samples)).astype(np.float32)
        moments = Moments.of(audio[: samples // 2])  # not the view's own: the input is used as given
        cfg = model.cfg
        subject = np.eye(len(cfg.subjects), dtype=np.float32)[1:2]
        emotion = np.eye(len(cfg.emotions), dtype=np.float32)[-1:]
        template = rng.normal(size=(1, cfg.n_vertices, 3)).astype(np.float32)
        state = rng.normal(size=(cfg.gru_layers, 1, cfg.gru_hidden)).astype(np.float32)
        want = torch_pass(model, audio, moments, frames, skip, emit, *map(torch.from_numpy, (subject, emotion,
                                                                                            template, state)))
        got = session.run(None, {"audio": audio[None], "moments": np.array([moments.mean, moments.var]),
                                 "frames": np.array(frames), "skip": np.array(skip), "emit": np.array(emit),
                                 "subject": subject, "emotion": emotion, "template": template, "state": state})
        assert got[0].shape == (1, emit, cfg.n_vertices, 3) and got[1].shape == state.shape
        worst = max(worst, *(float(np.abs(g - w).max()) for g, w in zip(got, want, strict=True)))
    return worst


# (frames, samples, skip, emit): one pass of 20 frames with 7 samples over; a streaming group with left
# context and look-ahead; audio shorter than its frames' own (fxh pads, upstream repeats the last pair);
# 1 frame (upstream needs 720 samples for it)
VIEWS = ((20, 640 * 20 + 7, 0, 20), (33, 640 * 33, 5, 20), (9, 640 * 9 - 1500, 2, 5), (1, 800, 0, 1))


@pytest.mark.parametrize("alignment", ["fxh", "upstream"])
def test_the_graph_is_the_torch_pass_at_every_length(alignment, tmp_path):
    model = random_decoder_model(alignment, V)
    path = str(tmp_path / "model.onnx")
    write_graph(model, path)  # traced at 8 frames: every view here has another length
    assert graph_deviation(model, path, VIEWS) <= TOLERANCE
    import onnx

    graph = onnx.load(path)
    assert [i.name for i in graph.graph.input] == list(INPUTS)
    assert max(o.version for o in graph.opset_import if o.domain in ("", "ai.onnx")) == OPSET


@pytest.mark.slow  # minutes on 2 busy cores: exporting and running hubert-base's 95 M parameters
def test_a_released_pth_of_hubert_base_exports_and_runs_as_itself(prepared, recording, tmp_path, capsys):
    """The authors' layout (hubert-base, random weights, BIWI's 14 subjects, the upstream alignment) →
    fxh-predict --export-onnx --dataset → fxh-predict on the .onnx, offline and streaming, against the .pth."""
    from kit import legacy_state

    from fxh_data.corpora.biwi import SUBJECTS

    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(23370, list(SUBJECTS), alignment="upstream"), pretrained=False).eval()
    torch.nn.init.normal_(model.fc.weight, std=0.01)  # the output sees the encoder and the decoder
    pth = tmp_path / "FaceXHuBERT.pth"
    torch.save(legacy_state(model), pth)
    onnx_path = str(tmp_path / "released.onnx")
    assert predict_main([str(pth), "--export-onnx", "-o", onnx_path, "--dataset", prepared, "--quiet"]) == 0
    card = read_card(onnx_path)
    assert (card.alignment, card.training, card.weights["released"], len(card.subjects)) == ("upstream", None, True, 14)
    assert card.manifest_sha256 == PreparedDataset(prepared).manifest.manifest_sha256
    for stream in ([], ["--stream", "--chunk-s", "0.4", "--lookahead-s", "0.2"]):
        out = {}
        for name, source, extra in (("pth", str(pth), ["--dataset", prepared]), ("onnx", onnx_path, [])):
            out[name] = str(tmp_path / f"{name}{len(stream)}.npy")
            assert predict_main([source, recording, "-o", out[name], "--subject", "F3", "--quiet", *extra,
                                 *stream]) == 0
        a, b = np.load(out["onnx"]), np.load(out["pth"])
        assert a.shape == b.shape == (42, 23370, 3) and np.abs(b - b[0]).max() > 0.01
        np.testing.assert_allclose(a, b, **RAW)


@pytest.fixture(scope="module")
def run(prepared, tmp_path_factory):
    from fxh_model.training.trainer import TrainOptions, train

    out = str(tmp_path_factory.mktemp("run") / "run")
    train(prepared, out, TrainOptions(epochs=1, encoder="tiny", lr=1e-2, freeze="conv", gru_hidden=16,
                                      preset="codetalker", progress=False))
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("audio") / "speech.wav"
    path.write_bytes(wav_bytes(noise_audio(1.7, 22050), 22050))  # resampled to 16 kHz by both
    return str(path)


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory):
    """{alignment: the .onnx} exported with fxh-predict --export-onnx (fxh: the run's own)."""
    folder = tmp_path_factory.mktemp("exported")
    out = {}
    for alignment in ("fxh", "upstream"):
        out[alignment] = str(folder / f"{alignment}.onnx")
        assert predict_main([run, "--export-onnx", "-o", out[alignment], "--alignment", alignment, "--quiet"]) == 0
    return out


@pytest.mark.parametrize("alignment", ["fxh", "upstream"])
@pytest.mark.parametrize("stream", [[], ["--stream", "--chunk-s", "0.3", "--lookahead-s", "0.2"]],
                         ids=["offline", "stream"])
def test_fxh_predict_runs_the_onnx_as_the_run(run, exported, recording, alignment, stream, tmp_path, capsys):
    outputs = {}
    for name, model, extra in (("torch", run, ["--alignment", alignment]), ("onnx", exported[alignment], [])):
        npy = str(tmp_path / name / "s.npy")
        assert predict_main([model, recording, "-o", npy, "--subject", "F3", "--emotion", "expressive",
                             "--json", *extra, *stream]) == 0
        outputs[name] = json.loads(capsys.readouterr().out)
    torch_r, onnx_r = outputs["torch"], outputs["onnx"]
    assert {k: v for k, v in onnx_r.items() if k not in ("npy", "weights")} == \
        {k: v for k, v in torch_r.items() if k not in ("npy", "weights")}
    assert onnx_r["weights"] == {"path": exported[alignment], "released": False, "epoch": 1}
    assert os.listdir(tmp_path / "onnx") == os.listdir(tmp_path / "torch") == ["s.npy"]
    a, b = np.load(onnx_r["npy"]), np.load(torch_r["npy"])
    assert a.shape == b.shape == (42, 23370, 3)
    np.testing.assert_allclose(a, b, **RAW)
    assert np.abs(b - b[0]).max() > 0.01  # the motion is no constant: the comparison compares something


def test_the_card_says_what_the_graph_is_and_was_trained_on(run, exported, prepared):
    card = read_card(exported["fxh"])
    config = read_run_config(run)
    assert (card.onnx_file, card.templates_file, card.opset, card.sample_rate, card.fps, card.alignment) == \
        ("fxh.onnx", "fxh.templates.npz", OPSET, 16000, 25.0, "fxh")
    assert card.manifest_sha256 == PreparedDataset(prepared).manifest.manifest_sha256
    assert card.motion.describe() == "vertices: 23370 of topology unnamed"
    assert (card.subjects, card.emotions, card.intensities) == (tuple(config["model"]["subjects"]),
                                                               ("neutral", "expressive"), ())
    assert card.training == config["train"] and card.evaluation is None
    assert [i.name for i in card.inputs] == list(INPUTS) and [o.name for o in card.outputs] == ["vertices", "state_out"]
    assert card.inputs[0].shape == ("1", "samples") and card.outputs[0].shape == ("1", "emit", "23370", "3")
    assert set(card.stats) == set(PreparedDataset(prepared).subjects)
    assert read_card(exported["upstream"]).alignment == "upstream"
    with open(exported["fxh"].replace(".onnx", ".card.json"), encoding="utf-8") as f:
        assert ModelCard.from_json(json.load(f)) == card


def test_export_with_the_eval_table(run, prepared, tmp_path, capsys):
    from fxh_cli.evaluate import main as eval_main

    assert eval_main([run, prepared, "--split", "test", "--json", "--no-surface", "--quiet"]) == 0
    table = tmp_path / "eval.json"
    table.write_text(capsys.readouterr().out)
    out = str(tmp_path / "m.onnx")
    assert predict_main([run, "--export-onnx", "-o", out, "--eval", str(table), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["card"] == str(tmp_path / "m.card.json")
    assert read_card(out).evaluation == json.loads(table.read_text())


def damaged(exported, tmp_path, what):
    """A copy of the fxh export, ``what`` done to it; the copy's .onnx."""
    import shutil

    for suffix in (".onnx", ".card.json", ".templates.npz"):
        shutil.copy(exported["fxh"].replace(".onnx", suffix), tmp_path / f"fxh{suffix}")
    what(tmp_path)
    return str(tmp_path / "fxh.onnx")


def card_edit(**changes):
    def edit(folder):
        path = folder / "fxh.card.json"
        card = json.loads(path.read_text())
        for key, value in changes.items():
            if value is None:
                del card[key]
            else:
                card[key] = value
        path.write_text(json.dumps(card))
    return edit


@pytest.mark.parametrize(("what", "line"), [
    (lambda f: (f / "fxh.onnx").write_bytes((f / "fxh.onnx").read_bytes() + b"\0"),
     "fxh.onnx: sha256 {onnx}… is not the {recorded}… its card {card} records: not the file that was exported"),
    (lambda f: (f / "fxh.card.json").unlink(),
     "{onnx_path}: no model card beside it (fxh.card.json, written by fxh-predict --export-onnx)"),
    (lambda f: (f / "fxh.templates.npz").unlink(), "fxh.templates.npz: unreadable"),
    (lambda f: ((f / "fxh.templates.npz").unlink(), os.mkfifo(f / "fxh.templates.npz")),
     "fxh.templates.npz: unreadable"),  # never opened for reading: no hang
    (card_edit(extra=1), "{card}: unknown field 'extra'"),
    (card_edit(alignment="sideways"), "{card}: field 'alignment' is 'sideways', expected one of fxh, upstream"),
    (card_edit(subjects=None), "{card}: field 'subjects' is missing"),
    (card_edit(onnx_file="../fxh.onnx"), "{card}: '../fxh.onnx' is not a file name beside the card"),
    (card_edit(architecture={"gru_layers": "2"}),
     "{card}: architecture field 'gru_layers' is '2', expected a positive integer"),
    (lambda f: (f / "fxh.card.json").write_bytes(b"\xff{"), "{card}: unreadable model card"),
], ids=["onnx-changed", "no-card", "no-templates", "templates-fifo", "unknown-field", "bad-alignment", "missing-field",
        "path-in-card", "bad-architecture", "not-json"])
def test_a_card_or_file_not_as_exported_is_one_line(exported, recording, tmp_path, capsys, what, line):
    onnx_path = damaged(exported, tmp_path, what)
    card = str(tmp_path / "fxh.card.json")
    with open(exported["fxh"].replace(".onnx", ".card.json"), encoding="utf-8") as f:
        recorded = json.load(f)["onnx_sha256"]
    onnx = hashlib.sha256((tmp_path / "fxh.onnx").read_bytes()).hexdigest()
    assert predict_main([onnx_path, recording, "-o", str(tmp_path / "s.npy")]) == 2
    got = one_line(capsys.readouterr().err)
    assert line.format(onnx=onnx[:12], recorded=recorded[:12], card=card, onnx_path=onnx_path) in got
    assert not os.path.exists(tmp_path / "s.npy")


def test_export_options_are_refused_in_one_line(run, exported, recording, tmp_path, capsys):
    out = str(tmp_path / "m.onnx")
    for args, line in (([run, recording, "--export-onnx", "-o", out], "AUDIO does not go with it"),
                       ([run, "--export-onnx", "-o", str(tmp_path / "m.npy")], "m.npy does not go with it"),
                       ([run, "--export-onnx", "-o", out, "--stream", "--subject", "F3"],
                        "--stream, --subject do not go with it"),
                       ([run, recording, "-o", str(tmp_path / "s.npy"), "--eval", out],
                        "--eval goes with --export-onnx"),
                       ([run, "-o", str(tmp_path / "s.npy")], "the following arguments are required: AUDIO")):
        with pytest.raises(SystemExit) as exit_:
            predict_main(args)
        assert exit_.value.code == 2 and line in capsys.readouterr().err
    assert predict_main([exported["fxh"], recording, "-o", str(tmp_path / "s.npy"), "--alignment", "upstream"]) == 2
    assert one_line(capsys.readouterr().err).endswith(
        f"{exported['fxh']} is an exported model: its card fixes the checkpoint, alignment and templates "
        "(--alignment cannot change them; export again with them)")
    assert predict_main([exported["fxh"], "--export-onnx", "-o", out]) == 2
    assert one_line(capsys.readouterr().err).endswith(
        f"{exported['fxh']} is exported already: --export-onnx takes a run or a released .pth")
    assert predict_main([run, "--export-onnx", "-o", exported["fxh"]]) == 2  # exists: only with --force
    assert "--force" in one_line(capsys.readouterr().err)
    assert not os.path.exists(out) and not os.path.exists(tmp_path / "s.npy")
