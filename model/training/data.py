"""What training and validation read: a split's samples as ``Item``s already conditioned for the
run (the subject's rows, the emotion input), and ``collate``, which pads items into one ``Batch``.

One item shape for both: training batches items of its own subjects (one subject row each);
validation scores each item with every row it has (a subject unseen in training: each training
subject's, as upstream evaluates unseen subjects).

What an item's model learns (``target``): a vertex dataset's (T, V, 3) vertices and its subject's
(V, 3) template, or a weights or parameters dataset's (T, C) motion and the template zeros(C): the
output layer then learns the motion itself (``ModelConfig.motion``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from fxh_data.corpora import natural_key
from fxh_data.dataset.reader import PreparedDataset, Sample
from fxh_data.dataset.torch_dataset import PaddedBatch, padded
from fxh_model.modes import ALIGNED
from fxh_model.network.facexhubert import emotion_input


def split_subjects(ds: PreparedDataset, keys: list[str]) -> list[str]:
    """The subjects of the samples ``keys``, in natural order (F1 … F8, M1 … M6), from their
    manifest records (no vertex is decoded)."""
    return sorted({ds.record(k).subject for k in keys}, key=natural_key)


@dataclass
class Item:
    """One sample, conditioned for a run: tensors are private float32 copies on the CPU."""

    key: str
    subject: torch.Tensor  # (C, S) one-hot rows over the run's S training subjects: the subject's own (C = 1),
    # or for a subject unseen in training every training subject's (C = S)
    emotion: torch.Tensor  # (n_emotions + n_intensities,): the emotion input (``emotion_input``)
    vertices: torch.Tensor  # (T, V, 3), normalised units; a channel dataset's (T, C) motion (``target``)
    audio: torch.Tensor  # (N,) 16 kHz mono, not standardised: the aligned span or the whole recording
    template: torch.Tensor  # (V, 3), normalised units; zeros (C,) for a channel dataset


class ConditionedSamples(torch.utils.data.Dataset):
    """The samples ``keys`` of ``ds`` as ``Item``s conditioned on the run's training ``subjects``;
    the audio is the scan's own floor(T·16000/fps) samples (``audio_context`` ALIGNED) or the whole
    recording they begin (FULL: as upstream encodes the whole ``_cut.wav``; the model crops to T
    frames). Safe to hand to DataLoader workers (``PreparedDataset`` pickles to its folder)."""

    def __init__(self, ds: PreparedDataset, keys: list[str], subjects: list[str], audio_context: str = ALIGNED) -> None:
        self.ds, self.keys, self.audio_context = ds, keys, audio_context
        eye = torch.eye(len(subjects))
        self.rows = {s: eye[i:i + 1] for i, s in enumerate(subjects)}
        self.unseen = eye  # a subject unseen in training: every training subject's row

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> Item:
        s = self.ds[self.keys[i]]
        audio = s.audio if self.audio_context == ALIGNED else s.audio_full
        motion, template = target(s)
        return Item(s.key, self.rows.get(s.subject, self.unseen),
                    emotion_input(self.ds.emotions, self.ds.intensities, s.emotion, s.intensity)[0],
                    _copy(motion), _copy(audio), _copy(template))

    def frames(self) -> list[int]:
        """T of every sample, in order, from the manifest (nothing is read from the shards)."""
        return [self.ds.record(k).frames for k in self.keys]


def target(s: Sample) -> tuple[np.ndarray, np.ndarray]:
    """(what the model outputs for sample ``s``, the template it adds to the output layer's): the
    (T, V, 3) vertices and (V, 3) template of a vertex dataset's sample; the (T, C) motion and zeros
    (C,) of a weights or parameters dataset's, whose ``vertices`` are None (module docstring)."""
    return (s.motion if s.vertices is None else s.vertices), s.template  # the reader's zeros (C,)


def _copy(array: np.ndarray) -> torch.Tensor:
    """A float32 tensor of its own (tensors over read-only memory maps would be unsafe to write to)."""
    return torch.from_numpy(np.array(array, dtype=np.float32))


@dataclass
class Batch(PaddedBatch):
    """B items of training subjects, padded with zeros to the longest (``collate``)."""

    keys: list[str]
    subject: torch.Tensor  # (B, S) float32: each sample's subject row
    emotion: torch.Tensor  # (B, n_emotions + n_intensities) float32
    frames: torch.Tensor  # (B,) int64, T_b
    samples: torch.Tensor  # (B,) int64, N_b: the audio's own samples
    vertices: torch.Tensor  # (B, max T_b, V, 3) float32, normalised units, zero past T_b (or (B, max T_b, C))
    audio: torch.Tensor  # (B, max N_b) float32, 16 kHz, zero past N_b
    template: torch.Tensor  # (B, V, 3) float32, normalised units (or (B, C) zeros)


def collate(items: list[Item]) -> Batch:
    """``Item``s → one ``Batch``, zero-padded to the longest sample. ValueError for no item, or an
    item with several subject rows (a subject unseen in training: validation's, not a batch's)."""
    if not items:
        raise ValueError("collate needs at least one item: a batch is never empty")
    several = [it.key for it in items if len(it.subject) != 1]
    if several:
        raise ValueError(f"collate: {several[0]}'s subject is not one of the run's training subjects")
    return Batch(keys=[it.key for it in items], subject=torch.cat([it.subject for it in items]),
                 emotion=torch.stack([it.emotion for it in items]),
                 frames=torch.tensor([len(it.vertices) for it in items], dtype=torch.int64),
                 samples=torch.tensor([len(it.audio) for it in items], dtype=torch.int64),
                 vertices=padded([it.vertices for it in items]), audio=padded([it.audio for it in items]),
                 template=torch.stack([it.template for it in items]))
