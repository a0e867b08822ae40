"""Checkpoints: safetensors weights + JSON (never pickle); the authors' released ``.pth``.

A run directory holds ``config.json`` (model config, the dataset's normalisation and subjects,
training options), ``templates.npz`` (copied from the dataset), ``checkpoints/`` (``last`` and
``best``: ``.safetensors`` weights, ``.json`` state, ``.optim.safetensors`` optimiser state),
``metrics.jsonl``, ``metrics.csv`` and ``loss.png``.
"""

from __future__ import annotations

import json
import os

import torch

from fxh_data.io.atomic import write_json

from .encoder import DEFAULT_ENCODER, legacy_key
from .facexhubert import FaceXHuBERT, ModelConfig

CONFIG = "config.json"
CHECKPOINTS = "checkpoints"


class CheckpointError(Exception):
    """A checkpoint that cannot be used (one line)."""


def save_weights(path: str, tensors: dict[str, torch.Tensor], metadata: dict | None = None) -> None:
    from safetensors.torch import save_file

    tmp = os.path.join(os.path.dirname(path), "." + os.path.basename(path) + ".partial")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, tmp,
              metadata={k: json.dumps(v) for k, v in (metadata or {}).items()})
    os.replace(tmp, path)


def load_weights(path: str) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    try:
        return load_file(path)
    except Exception as exc:  # safetensors raises SafetensorError, OSError
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None


def optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """The optimiser's state as flat tensors (safetensors) plus its JSON-able rest."""
    sd = optimizer.state_dict()
    tensors = {}
    for idx, st in sd["state"].items():
        for name, value in st.items():
            tensors[f"{idx}.{name}"] = value if torch.is_tensor(value) else torch.tensor(value)
    return tensors, {"param_groups": sd["param_groups"]}


def load_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], rest: dict) -> None:
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": rest["param_groups"]})


def resolve(checkpoint: str) -> tuple[str, str]:
    """A run directory (its best, else last, checkpoint) or a ``.safetensors`` file inside one →
    (weights path, run directory)."""
    if os.path.isdir(checkpoint):
        for name in ("best", "last"):
            path = os.path.join(checkpoint, CHECKPOINTS, f"{name}.safetensors")
            if os.path.exists(path):
                return path, checkpoint
        raise CheckpointError(f"{checkpoint}: no checkpoints/best.safetensors or last.safetensors in this run directory")
    if not os.path.exists(checkpoint):
        raise CheckpointError(f"{checkpoint}: no such file or run directory")
    run = os.path.dirname(os.path.dirname(os.path.abspath(checkpoint)))
    return checkpoint, run


def load_run(checkpoint: str, device: str = "cpu") -> tuple[FaceXHuBERT, dict, str]:
    """Model (eval mode), the run's config.json and the run directory."""
    if checkpoint.endswith((".pth", ".pt")):
        raise CheckpointError(f"{checkpoint}: a released .pth needs --dataset (its templates); see load_released")
    weights, run = resolve(checkpoint)
    cfg_path = os.path.join(run, CONFIG)
    try:
        with open(cfg_path) as f:
            config = json.load(f)
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{cfg_path}: cannot read the run's config ({exc})") from None
    model = FaceXHuBERT(ModelConfig(**config["model"]), pretrained=False)
    _load_into(model, load_weights(weights), weights)
    return model.to(device).eval(), config, run


def _load_into(model: FaceXHuBERT, state: dict[str, torch.Tensor], source: str) -> None:
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{source}: weights do not fit the model (missing {missing[:3]}, unexpected {unexpected[:3]})")


def load_released(path: str, subjects: list[str], device: str = "cpu", encoder: str = DEFAULT_ENCODER) -> FaceXHuBERT:
    """The authors' ``FaceXHuBERT.pth``: a plain state dict saved with torch 1.10 and the
    transformers-4.7 HuBERT naming. Loaded weights-only, with an explicit key remap; the
    architecture is read off the tensor shapes."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle-free loading refuses anything but tensors and containers
        raise CheckpointError(f"{path}: not a weights-only loadable state dict ({str(exc).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or "fc.weight" not in state or "obj_vector.weight" not in state:
        raise CheckpointError(f"{path}: not a FaceXHuBERT state dict (no fc / obj_vector weights)")
    state = {legacy_key(k): v for k, v in state.items()}
    n_subjects = state["obj_vector.weight"].shape[1]
    if n_subjects != len(subjects):
        raise CheckpointError(f"{path}: trained on {n_subjects} subjects, {len(subjects)} given for conditioning")
    hidden = state["gru.weight_hh_l0"].shape[1]
    layers = sum(1 for k in state if k.startswith("gru.weight_hh_l"))
    cfg = ModelConfig(n_vertices=state["fc.weight"].shape[0] // 3, subjects=list(subjects), gru_layers=layers,
                      gru_hidden=hidden, encoder=encoder)
    model = FaceXHuBERT(cfg, pretrained=False)
    _load_into(model, state, path)
    return model.to(device).eval()


def write_config(run: str, config: dict) -> None:
    write_json(os.path.join(run, CONFIG), config)
