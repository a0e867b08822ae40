"""Which torch device a command runs on."""

from __future__ import annotations

import torch

from fxh_model.modes import AUTO_DEVICE


def pick_device(name: str) -> torch.device:
    """``name`` as a torch device (``cuda:1``, ``cpu``…); ``auto``: cuda where there is one, then
    mps, then the CPU."""
    if name != AUTO_DEVICE:
        return torch.device(name)
    if torch.cuda.is_available():
        return torch.device("cuda")
    if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        return torch.device("mps")
    return torch.device("cpu")
