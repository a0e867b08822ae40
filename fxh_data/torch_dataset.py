"""A thin ``torch.utils.data.Dataset`` over ``PreparedDataset`` (needs the ``torch`` extra)."""

from __future__ import annotations

import numpy as np
import torch

from .reader import PreparedDataset


class TorchDataset(torch.utils.data.Dataset):
    """The samples of a prepared dataset (``split`` of ``preset``, default all of them), as dicts
    of tensors (private copies, safe to modify): ``vertices`` (T, V, 3) float32, normalised units;
    ``audio`` (⌊T·16000/fps⌋,) float32, 16 kHz mono, the span aligned with the frames, not
    standardised; ``template`` (V, 3) float32, normalised; ``subject`` (int, index into
    ``self.subjects``); ``emotion`` (int, an index into ``PreparedDataset.emotions``: BIWI 0
    neutral, 1 expressive); ``key`` (str). T varies from sample to sample, so a ``DataLoader``
    takes ``batch_size=1`` (the model's) or a ``collate_fn`` that pads."""

    def __init__(self, folder: str, split: str | None = None, preset: str | None = None) -> None:
        self.data = PreparedDataset(folder)
        self.keys = self.data.split(split, preset) if split else self.data.keys()
        self.subjects = self.data.subjects

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> dict:
        s = self.data[self.keys[i]]
        # Copies: tensors over read-only memory maps would be unsafe to write to.
        return {"key": s.key, "subject": self.subjects.index(s.subject), "emotion": s.emotion,
                "vertices": torch.from_numpy(np.array(s.vertices, dtype=np.float32)),
                "audio": torch.from_numpy(np.array(s.audio, dtype=np.float32)),
                "template": torch.from_numpy(np.array(s.template, dtype=np.float32))}
