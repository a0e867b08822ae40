"""fxh-train's options, torch-free: the command line takes its defaults from ``TrainOptions``
before it imports the model. A field that ``ModelConfig`` also has (the same name) is a model
option: ``model_options`` hands it to the model, and a resumed run keeps it."""

from __future__ import annotations

from dataclasses import dataclass, fields

from fxh_model.modes import ALIGNED, AUTO_DEVICE, FP32, FRONT_END_CACHE_BYTES, FXH
from fxh_model.network.encoder import DEFAULT_ENCODER


@dataclass
class TrainOptions:
    encoder: str = DEFAULT_ENCODER
    epochs: int = 100
    lr: float = 1e-4
    grad_accum: int = 1
    seed: int = 0
    device: str = AUTO_DEVICE
    preset: str | None = None  # split preset; default: the dataset's
    freeze: str = "paper"
    gru_layers: int = 2
    gru_hidden: int = 256
    save_every: int = 1
    resume: bool = False
    progress: bool = True
    alignment: str = FXH  # fxh or upstream (facexhubert's docstring)
    audio_context: str = ALIGNED  # what the encoder hears: the scan's own samples, or the whole recording ("full")
    batch_size: int = 1  # samples per step and process (the paper's: 1); the global batch is this × world size
    workers: int = 0  # DataLoader worker processes (0: read in the training process)
    precision: str = FP32  # fp32, bf16 or fp16 (autocast; fp16 with a gradient scaler)
    compile: bool = False  # torch.compile the decoder
    front_end_cache: bool = True  # keep the frozen conv front end's output per utterance (exact)
    front_end_cache_gb: float = FRONT_END_CACHE_BYTES / 2**30  # at most this much of it (GiB)


def model_options(opts: TrainOptions) -> dict:
    """The options that are ``ModelConfig`` fields (the same name), by name."""
    from fxh_model.network.facexhubert import ModelConfig

    model = {f.name for f in fields(ModelConfig)}
    return {f.name: getattr(opts, f.name) for f in fields(opts) if f.name in model}
