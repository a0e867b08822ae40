"""An exported predictor (``fxh_model.export.onnx``) run on onnxruntime, in place of the torch model:
``StreamingPredictor`` and so ``predict_file`` and ``fxh-predict`` drive an ``OnnxModel`` as they
drive a ``FaceXHuBERT``, one encoder pass (group) at a time, with the same inputs. Torch-free.
"""

from __future__ import annotations

import os

import numpy as np

from fxh_data.prepare.align import SAMPLE_RATE
from fxh_model.export.card import ModelCard, read_card

# onnxruntime's graph optimisation levels by name (SessionOptions.graph_optimization_level)
OPTIMIZATIONS = ("disable", "basic", "extended", "all")


class ModelTerms:
    """The few of ``ModelConfig``'s fields that prediction reads, from a card."""

    def __init__(self, card: ModelCard) -> None:
        self.output_fps, self.alignment, self.motion_rep = card.fps, card.alignment, card.motion
        self.subjects, self.emotions = list(card.subjects), list(card.emotions)
        self.intensities = list(card.intensities)
        self.gru_layers, self.gru_hidden = card.architecture["gru_layers"], card.architecture["gru_hidden"]
        # as ModelConfig's: a vertex model's is None, a channel model's its representation's JSON
        self.motion = None if card.motion.is_vertices else card.motion.to_json()

    @property
    def width(self) -> int:
        return self.motion_rep.width

    @property
    def channels(self) -> list[str] | None:
        return None if self.motion is None else list(self.motion["channels"])


class OnnxModel:
    """``path`` (a .onnx with its card beside it, checked by ``read_card``) in an onnxruntime session on
    the CPU. ``threads``: intra-op threads (None: onnxruntime's default, one per core);
    ``optimization``: one of ``OPTIMIZATIONS`` (default all); ``terms``: instead of the card's, the
    model's config (a graph ``write_graph`` wrote alone, as the benchmark does: no card is read)."""

    def __init__(self, path: str, threads: int | None = None, optimization: str = "all",
                 providers: tuple[str, ...] = ("CPUExecutionProvider",), terms=None) -> None:
        import onnxruntime as ort

        self.path = path
        self.card = read_card(path) if terms is None else None
        self.cfg = ModelTerms(self.card) if terms is None else terms
        options = ort.SessionOptions()
        options.graph_optimization_level = {
            "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL, "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
            "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
            "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}[optimization]
        if threads is not None:
            options.intra_op_num_threads = threads
        options.log_severity_level = 3  # errors only: not the optimiser's notes
        self.session = ort.InferenceSession(os.fspath(path), options, providers=list(providers))

    def samples_per_frame(self) -> float:
        return SAMPLE_RATE / self.cfg.output_fps

    def frame_samples(self, frames: int) -> int:
        """The samples ``frames`` output frames own: floor(T·16000/fps)."""
        return int(frames * SAMPLE_RATE / self.cfg.output_fps)

    def run_group(self, audio: np.ndarray, moments: tuple[float, float], frames: int, skip: int, emit: int,
                  subject: np.ndarray, emotion: np.ndarray, template: np.ndarray,
                  state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """One pass (the card's inputs): ``audio`` (n,) float32 raw samples of the view, ``moments``
        (mean, variance), ``frames`` of the view, frames [skip, skip + emit) decoded, ``subject``
        (1, S), ``emotion`` (1, E + I), ``template`` (1, V, 3) normalised, ``state`` (None at the
        start) → (vertices (1, emit, V, 3) normalised float32, state)."""
        if state is None:
            state = np.zeros((self.cfg.gru_layers, 1, self.cfg.gru_hidden), np.float32)
        feeds = {"audio": np.ascontiguousarray(audio, np.float32)[None], "moments": np.asarray(moments, np.float64),
                 "frames": np.asarray(frames, np.int64), "skip": np.asarray(skip, np.int64),
                 "emit": np.asarray(emit, np.int64), "subject": subject, "emotion": emotion, "template": template,
                 "state": state}
        vertices, state = self.session.run(None, feeds)
        return vertices, state
