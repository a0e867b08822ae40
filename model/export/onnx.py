"""Export a trained predictor to ONNX: the whole of one encoder pass of ``fxh-predict`` as a graph
of dynamic length, with its model card (``fxh_model.export.card``) and the subjects' templates beside it.

The graph is one group of ``fxh_model.inference.stream.StreamingPredictor`` (offline prediction's
20 s windows are such groups): raw 16 kHz samples of the encoder's view and their moments in,
standardised in float64 as ``Moments.standardise``, aligned per the model's alignment
(``FaceXHuBERT._aligned`` / ``_adjusted``: fxh's padding to centred frames or upstream's pairing,
written as index arithmetic on the graph's tensors so that every length stays dynamic), HuBERT's
conv front end and transformer, then the conditioned GRU over frames [skip, skip + emit) of the
view, carrying its state, and the output layer plus the template: normalised vertices out. One pass
over a whole recording is ``skip`` 0, ``emit`` = ``frames``, zero state. The card's ``inputs`` and
``outputs`` say the rest.

Exported by torch.onnx's TorchScript exporter (``dynamo=False``) at opset ``OPSET``: it traces
the size arithmetic into the graph (Shape, Gather, Range ops), so the length of the audio and the
frame count stay inputs (tests/test_onnx.py runs lengths other than the traced one); torch.export's
exporter (``dynamo=True``) needs onnxscript, which fxh does not install. Output fps must divide 50 (BIWI's 25 fps does):
the non-integer ratio's interpolation (VOCASET's 30 fps) is not exported.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import asdict

import torch
from torch import nn

from fxh_data import __version__
from fxh_data.errors import UsageError
from fxh_data.io.atomic import npz_bytes, replacing, write_bytes, write_json
from fxh_data.prepare.align import SAMPLE_RATE
from fxh_model.export.card import CARD_FORMAT, ModelCard, TensorSpec, card_path, sha256_file, templates_path
from fxh_model.inference.stream import VARIANCE_EPS
from fxh_model.modes import FXH
from fxh_model.network.facexhubert import CONV_FIELD, CONV_STRIDE, FaceXHuBERT

OPSET = 17  # LayerNormalization's opset (the transformer's layer norms as one op each)
INPUTS = ("audio", "moments", "frames", "skip", "emit", "subject", "emotion", "template", "state")
OUTPUTS = ("vertices", "state_out")
# ModelConfig fields the card writes at its top level (the rest is its "architecture")
CARD_FIELDS = {"n_vertices", "subjects", "emotions", "intensities", "alignment", "output_fps", "motion"}


def frame_dims(cfg) -> tuple[int, ...]:
    """One output frame's shape: (V, 3) for a vertex model, (C,) for a weights or parameters model."""
    return (cfg.n_vertices, 3) if cfg.motion is None else (cfg.width,)


class OnnxGraph(nn.Module):
    """``model`` (eval mode) as the exported graph: ``forward`` of the inputs ``INPUTS`` (shapes in
    ``tensor_specs``) → (vertices (1, emit, V, 3) float32 normalised, GRU state (layers, 1, hidden))."""

    def __init__(self, model: FaceXHuBERT) -> None:
        super().__init__()
        if model.ratio != int(model.ratio):
            raise UsageError(f"ONNX export needs an output rate that divides {SAMPLE_RATE // CONV_STRIDE} fps; "
                             f"this model's is {model.cfg.output_fps:g} fps")
        self.model = model

    def forward(self, audio: torch.Tensor, moments: torch.Tensor, frames: torch.Tensor, skip: torch.Tensor,
                emit: torch.Tensor, subject: torch.Tensor, emotion: torch.Tensor, template: torch.Tensor,
                state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        m = self.model
        x = ((audio[0].double() - moments[0]) / torch.sqrt(moments[1] + VARIANCE_EPS)).float()
        if m.cfg.alignment == FXH:
            x = self._padded(x, frames)
        enc = m.audio_encoder
        h = enc.encoder(enc.feature_projection(enc.feature_extractor(x[None]).transpose(1, 2))).last_hidden_state[0]
        k, d = int(m.ratio), h.shape[1]
        if m.cfg.alignment == FXH:  # the first k·T states, consecutive k concatenated
            feats = h[torch.arange(k * frames)].reshape(-1, k * d)
        else:  # the odd last state dropped, pairs concatenated, the last pair repeated past the audio
            pairs = h.new_zeros((), dtype=torch.int64) + h.shape[0] // k
            paired = h[torch.arange(k * pairs)].reshape(-1, k * d)
            feats = paired[torch.minimum(torch.arange(frames), torch.minimum(pairs, frames) - 1)]
        feats = feats[torch.arange(emit) + skip]
        return m.decode(feats[None], subject, emotion, template, state)

    def _padded(self, x: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
        """``FaceXHuBERT._aligned`` (fxh) of a standardised (N,) view, N and T graph values: the
        zero padding as a gather of the samples, zeros outside them."""
        m = self.model
        n = x.new_zeros((), dtype=torch.int64) + x.shape[0]
        own = torch.minimum(n, torch.floor(frames.double() * SAMPLE_RATE / m.cfg.output_fps).long())
        want = torch.ceil(frames.double() * m.ratio).long()
        need = torch.clamp(CONV_STRIDE * (want - 1) + CONV_FIELD - own, min=0)
        left = need // 2
        right = torch.clamp(need - left - (n - own), min=0)
        index = torch.arange(n + left + right) - left
        inside = (index >= 0) & (index < n)
        return torch.where(inside, x[torch.clamp(index, 0, x.shape[0] - 1)], torch.zeros((), dtype=x.dtype))


def tensor_specs(model: FaceXHuBERT) -> tuple[tuple[TensorSpec, ...], tuple[TensorSpec, ...]]:
    """The graph's inputs and outputs, as the card describes them."""
    cfg = model.cfg
    n_emotion = len(cfg.emotions) + len(cfg.intensities)
    gru = (str(cfg.gru_layers), "1", str(cfg.gru_hidden))
    fxh, vertices = cfg.alignment == FXH, cfg.motion is None
    least = CONV_FIELD + CONV_STRIDE * (int(model.ratio) - 1)
    view = ("the encoder's view: from its first frame, at least the frames' own floor(frames·16000/fps) samples "
            "(fewer are zero-padded; more are right context)" if fxh else
            f"the encoder's view from its first frame, as it is (upstream alignment: at least {least} samples)")
    inputs = (
        TensorSpec(name="audio", dtype="float32", shape=("1", "samples"), unit="full scale (±1), 16000 Hz mono",
                   description=view),
        TensorSpec(name="moments", dtype="float64", shape=("2",), unit="full scale, squared for the variance",
                   description="[mean, variance] the audio is standardised with, (x − mean) / sqrt(variance + "
                               f"{VARIANCE_EPS:g}) in float64: offline, the whole recording's (with the fxh "
                               "alignment cut or zero-padded to its frames' own samples); streaming, every sample "
                               "from the start to the view's end"),
        TensorSpec(name="frames", dtype="int64", shape=(), unit=f"frames at {cfg.output_fps:g} fps",
                   description="the output frames T the view covers (a recording of N samples has "
                               "max(1, round(N·fps/16000)))"),
        TensorSpec(name="skip", dtype="int64", shape=(), unit="frames",
                   description="the view's first frames that are left context, not decoded (0 for one pass)"),
        TensorSpec(name="emit", dtype="int64", shape=(), unit="frames",
                   description="frames decoded after skip (skip + emit ≤ frames; the rest is look-ahead)"),
        TensorSpec(name="subject", dtype="float32", shape=("1", str(len(cfg.subjects))), unit="one-hot",
                   description="the training subject whose style conditions the output, in the card's subjects order"),
        TensorSpec(name="emotion", dtype="float32", shape=("1", str(n_emotion)), unit="one-hot",
                   description="the emotion's one-hot in the card's emotions order, then its intensity's in the "
                               "card's intensities order (zeros where the data has none)"),
        TensorSpec(name="template", dtype="float32", shape=("1", *map(str, frame_dims(cfg))),
                   unit="normalised (the card's stats map to raw units)" if vertices else "the channels' own units",
                   description="the subject's neutral face (templates file: '<subject>.normalised')" if vertices
                   else "zeros: a channel model predicts the motion itself"),
        TensorSpec(name="state", dtype="float32", shape=gru, unit="GRU hidden state",
                   description="zeros at a recording's start; the previous pass's state_out after"),
    )
    outputs = (
        TensorSpec(name="vertices", dtype="float32", shape=("1", "emit", *map(str, frame_dims(cfg))),
                   unit="normalised: raw = stats' denormalise (faceXhubert: v·scale + mean)" if vertices
                   else "the channels' own units, in the card's motion.channels order",
                   description=f"frames skip … skip + emit − 1 of the view, at {cfg.output_fps:g} fps"),
        TensorSpec(name="state_out", dtype="float32", shape=gru, unit="GRU hidden state",
                   description="the state after the last emitted frame: the next pass's state"),
    )
    return inputs, outputs


def example_inputs(model: FaceXHuBERT, frames: int = 8) -> tuple[torch.Tensor, ...]:
    """Inputs of ``frames`` frames to trace the graph with (any lengths: they stay dynamic)."""
    cfg = model.cfg
    torch.manual_seed(0)
    n_emotion = len(cfg.emotions) + len(cfg.intensities)
    return (torch.randn(1, model.frame_samples(frames) + CONV_FIELD), torch.tensor([0.0, 1.0], dtype=torch.float64),
            torch.tensor(frames), torch.tensor(1), torch.tensor(frames - 2), torch.eye(len(cfg.subjects))[:1],
            torch.eye(n_emotion)[:1], torch.zeros(1, *frame_dims(cfg)),
            torch.zeros(cfg.gru_layers, 1, cfg.gru_hidden))


def write_graph(model: FaceXHuBERT, path: str) -> None:
    """The graph of ``model`` (moved to the CPU, eval mode) as an ONNX file at ``path`` (atomic), checked
    by onnx's checker."""
    import onnx

    graph = OnnxGraph(model.cpu().eval()).eval()
    with replacing(path) as tmp, warnings.catch_warnings(), torch.no_grad():
        # the deprecation of this exporter, and tracer notes on values that are constants of the model
        warnings.simplefilter("ignore")
        torch.onnx.export(graph, example_inputs(model), tmp, dynamo=False, opset_version=OPSET,
                          input_names=list(INPUTS), output_names=list(OUTPUTS),
                          dynamic_axes={"audio": {1: "samples"}, "vertices": {1: "emit"}})
        onnx.checker.check_model(tmp)


def export_onnx(source: str, out: str, pointer: str | None = None, dataset: str | None = None,
                alignment: str | None = None, evaluation: dict | None = None) -> dict:
    """Write ``out`` (.onnx), its card and its templates from the model ``fxh-predict`` would load
    for ``source``, ``pointer``, ``dataset`` and ``alignment`` (``Predictor.from_checkpoint``; always on
    the CPU); ``evaluation``: an ``fxh-eval --json`` result for the card. Returns {"onnx", "card",
    "templates", "opset", "sha256"}. The card's ``manifest_sha256`` is the seal of the dataset the run
    trained on (for the authors' released weights: of ``dataset``, whose templates it carries)."""
    from fxh_data.dataset.manifest import CHECKSUM_FIELD
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.motion.representation import Representation
    from fxh_model.checkpoint import read_run_config
    from fxh_model.inference.predict import Predictor, pick_weights, released

    predictor = Predictor.from_checkpoint(source, pointer, "cpu", dataset, alignment)
    model, cfg = predictor.model, predictor.model.cfg
    run = {} if released(source) else read_run_config(pick_weights(source, pointer)[1])
    trained = dict(run.get("dataset") or {})
    manifest = PreparedDataset(dataset).manifest if dataset else None
    if "representation" in trained:
        motion = Representation.from_json(trained["representation"], "the run's dataset representation")
    else:
        motion = manifest.motion if manifest is not None else Representation.vertices_of(cfg.n_vertices)
    seal = trained.get(CHECKSUM_FIELD, manifest.manifest_sha256 if manifest is not None and not run else None)
    write_graph(model, out)
    templates = templates_path(out)
    write_bytes(templates, npz_bytes({**({} if predictor.faces is None else {"faces": predictor.faces}),
                                      **{f"{s}.normalised": t for s, t in predictor.templates.items()}}))
    inputs, outputs = tensor_specs(model)
    card = ModelCard(
        format=CARD_FORMAT, fxh_version=__version__, onnx_file=os.path.basename(out), onnx_sha256=sha256_file(out),
        opset=OPSET, exporter=f"torch.onnx (TorchScript exporter), torch {torch.__version__}",
        templates_file=os.path.basename(templates), templates_sha256=sha256_file(templates),
        sample_rate=SAMPLE_RATE, fps=cfg.output_fps, alignment=cfg.alignment, motion=motion,
        subjects=tuple(cfg.subjects), emotions=tuple(cfg.emotions), intensities=tuple(cfg.intensities),
        manifest_sha256=seal, stats={s: st.to_json() for s, st in predictor.stats.items()},
        inputs=inputs, outputs=outputs,
        architecture={k: v for k, v in asdict(cfg).items() if k not in CARD_FIELDS},
        dataset={k: v for k, v in trained.items() if k not in ("path", "representation")},
        training=run.get("train"),
        weights={**predictor.checkpoint.to_json(), "sha256": sha256_file(predictor.checkpoint.path)},
        evaluation=evaluation)
    write_json(card_path(out), card.to_json())
    return {"onnx": out, "card": card_path(out), "templates": templates, "opset": OPSET, "sha256": card.onnx_sha256}
