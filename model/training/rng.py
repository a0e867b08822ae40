"""Every random generator training draws from: seeded together, saved with a checkpoint and
restored from it, so a resumed run draws what the uninterrupted one drew."""

from __future__ import annotations

import random

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seed every generator training draws from: torch's (CPU and CUDA), numpy's global one
    (transformers draws hubert-base's SpecAugment masks from it) and Python's ``random``."""
    torch.manual_seed(seed)  # every CUDA device too
    np.random.seed(seed % 2**32)
    random.seed(seed)


def rng_state() -> tuple[dict[str, torch.Tensor], dict]:
    """Every generator's state, as tensors (safetensors) and the JSON-able rest."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    tensors = {"rng.torch": torch.get_rng_state(), "rng.numpy": torch.from_numpy(keys.astype(np.int64)),
               "rng.python": torch.tensor(internal, dtype=torch.int64)}
    if torch.cuda.is_available():
        tensors.update({f"rng.cuda.{i}": s for i, s in enumerate(torch.cuda.get_rng_state_all())})
    return tensors, {"numpy": [kind, int(pos), int(has_gauss), float(gauss)], "python": [version, gauss_next]}


def restore_rng(tensors: dict[str, torch.Tensor], rest: dict) -> None:
    """Inverse of ``rng_state``; takes its entries out of ``tensors``."""
    torch.set_rng_state(tensors.pop("rng.torch"))
    kind, pos, has_gauss, gauss = rest["numpy"]
    np.random.set_state((kind, tensors.pop("rng.numpy").numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, gauss_next = rest["python"]
    random.setstate((version, tuple(tensors.pop("rng.python").tolist()), gauss_next))
    cuda = [tensors.pop(k) for k in sorted((k for k in list(tensors) if k.startswith("rng.cuda.")),
                                           key=lambda k: int(k.rsplit(".", 1)[1]))]
    if cuda and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(cuda)
