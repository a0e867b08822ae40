"""A thin ``torch.utils.data.Dataset`` over ``PreparedDataset`` (needs the ``torch`` extra), a
collate that pads samples of different lengths into one ``Batch``, and the seeded, length-bucketed
batch order training draws (``BucketBatches``), shardable across distributed ranks."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from fxh_data.dataset.reader import PreparedDataset
from fxh_data.errors import DatasetError, UsageError

AUDIO_CONTEXTS = ("aligned", "full")  # the scan's own span of the recording, or all of it
NO_INTENSITY = -1  # ``intensity`` of a sample whose corpus gives none
BUCKET_BATCHES = 8  # batches drawn together and sorted by length: less padding, still shuffled
EPOCH_SEED_STRIDE = 100_003  # epoch e of seed s shuffles with s·stride + e (fxh-train's order since its start)
GENERATOR_SEEDS = (-(2**63), 2**64 - 1)  # the seeds torch.Generator.manual_seed takes


class TorchDataset(torch.utils.data.Dataset):
    """The samples of a prepared dataset (``split`` of ``preset``, default all of them), as dicts
    of tensors (private copies, safe to modify): ``vertices`` (T, V, 3) float32, normalised units
    (for a dataset of weights or parameters its motion, (T, C) float32 in the manifest's channel
    order, and ``template`` zeros (C,));
    ``audio`` float32, 16 kHz mono, not standardised: with ``audio="aligned"`` the span aligned
    with the frames, (⌊T·16000/fps⌋,), with ``audio="full"`` the whole recording that span begins
    (N,) (``Sample.audio_full``); ``template`` (V, 3) float32, normalised; ``subject`` (int, index
    into ``self.subjects``); ``emotion`` (int, an index into ``PreparedDataset.emotions``: BIWI 0
    neutral, 1 expressive); ``intensity`` (int, the emotion's intensity; -1 where the sample has
    none); ``frames`` (int, T); ``key`` (str). T varies from sample to sample, so a ``DataLoader``
    takes ``batch_size=1`` (the model's) or ``collate_fn=pad_collate``.

    Safe to hand to DataLoader workers under the default (fork) start method."""

    def __init__(self, folder: str, split: str | None = None, preset: str | None = None,
                 audio: str = "aligned") -> None:
        if audio not in AUDIO_CONTEXTS:
            raise UsageError(f"unknown audio context {audio!r}; choose one of {', '.join(AUDIO_CONTEXTS)}")
        self.data = PreparedDataset(folder)
        self.keys = self.data.split(split, preset) if split else self.data.keys()
        self.subjects = self.data.subjects
        self.audio = audio

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int) -> dict:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
            raise DatasetError(f"{self.data.folder}: a TorchDataset item is looked up by its position (int), "
                               f"not {type(i).__name__}")
        if not -len(self.keys) <= i < len(self.keys):
            raise IndexError(f"item {i} of a TorchDataset of {len(self.keys)} samples of {self.data.folder}")
        s = self.data[self.keys[i]]
        audio = s.audio if self.audio == "aligned" else s.audio_full
        motion = s.vertices if s.motion is None else s.motion
        # Copies: tensors over read-only memory maps would be unsafe to write to.
        return {"key": s.key, "subject": self.subjects.index(s.subject), "emotion": s.emotion,
                "intensity": NO_INTENSITY if s.intensity is None else s.intensity, "frames": motion.shape[0],
                "vertices": torch.from_numpy(np.array(motion, dtype=np.float32)),
                "audio": torch.from_numpy(np.array(audio, dtype=np.float32)),
                "template": torch.from_numpy(np.array(s.template, dtype=np.float32))}

    def frames(self) -> list[int]:
        """T of every sample, in order, from the manifest (nothing is read from the shards)."""
        return [self.data.record(k).frames for k in self.keys]


class PaddedBatch:
    """What a dataclass of padded tensors (``samples`` (B,) int64 and ``audio`` (B, max N_b) among
    its fields) does: each sample's own audio, pinned copies, a move to a device."""

    def audios(self) -> list[torch.Tensor]:
        """Each sample's own audio, (N_b,) float32 (views)."""
        return [self.audio[b, :n] for b, n in enumerate(self.samples.tolist())]

    def _map(self, f):
        return type(self)(**{x.name: f(v) if isinstance(v := getattr(self, x.name), torch.Tensor) else v
                             for x in fields(self)})

    def pin_memory(self):
        """Called by a ``DataLoader`` with ``pin_memory=True``: page-locked copies, for a fast,
        asynchronous copy to a CUDA device."""
        return self._map(torch.Tensor.pin_memory)

    def to(self, device: torch.device):
        return self._map(lambda t: t.to(device, non_blocking=True))


@dataclass
class Batch(PaddedBatch):
    """B samples, padded with zeros to the longest (``pad_collate``)."""

    keys: list[str]
    subject: torch.Tensor  # (B,) int64, index into TorchDataset.subjects
    emotion: torch.Tensor  # (B,) int64, index into PreparedDataset.emotions
    intensity: torch.Tensor  # (B,) int64, -1 for none
    frames: torch.Tensor  # (B,) int64, T_b
    samples: torch.Tensor  # (B,) int64, N_b: the audio's own samples
    vertices: torch.Tensor  # (B, max T_b, V, 3) float32, normalised units, zero past T_b; (B, max T_b, C): channels
    audio: torch.Tensor  # (B, max N_b) float32, 16 kHz, zero past N_b
    template: torch.Tensor  # (B, V, 3) float32, normalised units; (B, C) zeros: channels


def pad_collate(items: list[dict]) -> Batch:
    """``TorchDataset`` items → one ``Batch``, zero-padded to the longest sample."""
    if not items:
        raise ValueError("pad_collate needs at least one item: a batch is never empty")
    ints = {name: torch.tensor([it[name] for it in items], dtype=torch.int64)
            for name in ("subject", "emotion", "intensity", "frames")}
    return Batch(keys=[it["key"] for it in items], **ints,
                 samples=torch.tensor([len(it["audio"]) for it in items], dtype=torch.int64),
                 vertices=padded([it["vertices"] for it in items]), audio=padded([it["audio"] for it in items]),
                 template=torch.stack([it["template"] for it in items]))


def padded(tensors: list[torch.Tensor]) -> torch.Tensor:
    """(B, max L_b, …): each (L_b, …) tensor, zeros past L_b. What ``pad_sequence(batch_first=True)``
    gives, writing each element once: it zero-fills the whole batch before copying the samples
    in, a second pass over the batch's vertices, the largest tensor of training. One tensor is
    returned as a view (B = 1: nothing to pad)."""
    if len(tensors) == 1:
        return tensors[0][None]
    out = torch.empty((len(tensors), max(len(t) for t in tensors), *tensors[0].shape[1:]), dtype=tensors[0].dtype,
                      device=tensors[0].device)
    for row, t in zip(out, tensors, strict=True):
        row[: len(t)].copy_(t)
        row[len(t):].zero_()
    return out


def _is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


class BucketBatches(torch.utils.data.Sampler):
    """The batches of one epoch, for a ``DataLoader``'s ``batch_sampler`` (call ``set_epoch``
    first, as for ``DistributedSampler``). The epoch's order is a permutation seeded by (seed,
    epoch). With one sample per global batch (``batch_size`` × ``world`` = 1) it is the batch order
    itself. Otherwise it is cut into runs of ``BUCKET_BATCHES`` global batches, each run sorted by
    length (less padding) and cut into global batches of ``batch_size`` × ``world`` samples (the
    last may be smaller), and the global batches are shuffled by the same generator. Rank ``rank``
    of ``world`` takes every world-th sample of each global batch (``share``); a rank whose share
    of a short last batch is empty is given the batch's first sample, to be weighted zero
    (``weights``), so that every rank takes every step."""

    def __init__(self, lengths: list[int], batch_size: int, seed: int, rank: int = 0, world: int = 1) -> None:
        """ValueError (one line) unless ``lengths`` are integers ≥ 0, ``batch_size`` and ``world``
        integers ≥ 1, ``rank`` one from 0 to world - 1 and ``seed`` an integer."""
        if not isinstance(lengths, (list, tuple)) or not all(_is_int(n) and n >= 0 for n in lengths):
            raise ValueError("BucketBatches: lengths must be a list of integers ≥ 0 (TorchDataset.frames())")
        for name, value in (("batch_size", batch_size), ("world", world)):
            if not _is_int(value) or value < 1:
                raise ValueError(f"BucketBatches: {name} {value!r} must be an integer ≥ 1")
        if not _is_int(rank) or not 0 <= rank < world:
            raise ValueError(f"BucketBatches: rank {rank!r} must be an integer from 0 to {world - 1} (world {world})")
        if not _is_int(seed):
            raise ValueError(f"BucketBatches: seed {seed!r} must be an integer")
        self.lengths, self.batch_size, self.seed, self.rank, self.world = lengths, batch_size, seed, rank, world
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        """ValueError (one line) unless ``epoch`` is an integer ≥ 0 that, with the seed, makes a
        seed of torch's generators (``GENERATOR_SEEDS``)."""
        if not _is_int(epoch) or epoch < 0:
            raise ValueError(f"BucketBatches: epoch {epoch!r} must be an integer ≥ 0")
        lo, hi = GENERATOR_SEEDS
        if not lo <= self.seed * EPOCH_SEED_STRIDE + epoch <= hi:
            raise ValueError(f"BucketBatches: seed {self.seed} and epoch {epoch} make a generator seed out of "
                             f"torch's range; choose a seed from {-(-lo // EPOCH_SEED_STRIDE)} to "
                             f"{hi // EPOCH_SEED_STRIDE - 1}")
        self.epoch = epoch

    def global_batches(self) -> list[list[int]]:
        """This epoch's global batches: indices into ``lengths``."""
        g = torch.Generator().manual_seed(self.seed * EPOCH_SEED_STRIDE + self.epoch)
        order = torch.randperm(len(self.lengths), generator=g).tolist()
        size = self.batch_size * self.world
        if size == 1:
            return [[i] for i in order]
        run = size * BUCKET_BATCHES
        batches = []
        for start in range(0, len(order), run):
            bucket = sorted(order[start:start + run], key=lambda i: self.lengths[i])  # stable: ties keep the draw
            batches += [bucket[j:j + size] for j in range(0, len(bucket), size)]
        return [batches[i] for i in torch.randperm(len(batches), generator=g).tolist()]

    def share(self, batch: list[int]) -> list[int]:
        return batch[self.rank::self.world] or batch[:1]

    def weights(self) -> list[float]:
        """Per batch of this rank: the factor on its mean loss that makes the gradient averaged
        over the ranks (DistributedDataParallel) the mean over the global batch's samples:
        world · (own samples) / (global batch's samples); 0 for a stand-in sample."""
        return [self.world * len(b[self.rank::self.world]) / len(b) for b in self.global_batches()]

    def __iter__(self):
        return iter([self.share(b) for b in self.global_batches()])

    def __len__(self) -> int:
        return -(-len(self.lengths) // (self.batch_size * self.world))
