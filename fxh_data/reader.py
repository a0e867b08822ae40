"""Map-style reader of a prepared dataset: numpy only, random access by key, zero copies.

Each shard is memory-mapped once; a sample's arrays are views into it at the manifest's
``data_offset``, so reading a sample costs page faults on the bytes actually touched.

>>> ds = PreparedDataset("prepared/")
>>> s = ds["F1_41"]
>>> s.vertices.shape, s.audio.shape        # (T, V, 3) float32 normalised, (floor(T·16000/fps),) float32 16 kHz
>>> s.audio_full.shape                     # (N,): the whole recording, of which s.audio is the aligned span
>>> ds.split("train")                      # keys of the default preset's train split
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .errors import DatasetError, InputError
from .io.archive import open_regular
from .manifest import emotion_intensities, emotion_labels, load_manifest
from .normalize import SubjectStats, denormalise
from .remote import local_folder
from .shards import AUDIO, FRAMESTATS, OFFSETS, VERTICES


@dataclass
class Sample:
    """One sample. Arrays are read-only views into the memory-mapped shard (copy before writing
    to them), except ``vertices`` of a ``--float16`` dataset, which are decoded into a new array.
    Units: normalised (the dataset's recipe; ``PreparedDataset.to_raw`` maps back to the corpus'
    units); audio 16 kHz mono as decoded (PCM full scale is ±1), not standardised (the model does
    that). T frames at the manifest's ``fps`` (BIWI 25, VOCASET 30) own ⌊T·16000/fps⌋ samples
    (T·640 at 25 fps)."""

    key: str
    subject: str
    sentence: int | None  # the corpus' sentence id (BIWI 1–80); None where the corpus gives none
    emotion: int  # index into ``PreparedDataset.emotions`` (BIWI: 0 neutral, 1 expressive)
    vertices: np.ndarray  # (T, V, 3) float32, normalised units (read-only view unless float16-encoded)
    # (floor(T·16000/fps),) float32 (T·640 at 25 fps), 16 kHz mono, as decoded (not standardised): the span
    # aligned with the frames
    audio: np.ndarray
    template: np.ndarray  # (V, 3) float32, the subject's normalised template
    framestats: np.ndarray | None  # (T, 4) float64, codetalker recipe only
    meta: dict  # the manifest's record
    # (N,) float32: the whole recording (the aligned span is its first samples); = audio for datasets of schema 1
    audio_full: np.ndarray
    intensity: int | None = None  # the emotion's intensity, where the corpus gives one


class PreparedDataset:
    """A prepared dataset folder: ``ds[key]`` or ``ds[i]`` (in key order) is a ``Sample``.

    Opening reads ``manifest.json`` (checked against its schema unless ``check_schema=False``) and
    ``templates.npz``; shards are memory-mapped on first use. A missing or unreadable manifest or
    templates file raises ``DatasetError`` (one line). It does not verify checksums of a local
    folder: that is ``fxh_data.validate.validate``. A URL (``https://…``, ``s3://…``) is first
    streamed into a verified local cache (``fxh_data.remote.local_folder``); ``folder`` is then
    the cache folder. A dataset pickles to its folder and manifest, never the shards' bytes, so it
    can be sent to DataLoader workers under any start method (spawn, forkserver, fork)."""

    def __init__(self, folder: str, check_schema: bool = True) -> None:
        self.folder = local_folder(folder)
        self.manifest = load_manifest(self.folder, check_schema)
        self._records = {r["key"]: r for r in self.manifest["samples"]}
        self._keys = [r["key"] for r in self.manifest["samples"]]
        self._maps: dict[str, np.memmap] = {}
        self._templates = self._load_templates()
        self._stats = {s: SubjectStats.from_json(d) for s, d in self.manifest["normalisation"]["subjects"].items()}

    def _load_templates(self) -> dict[str, np.ndarray]:
        path = os.path.join(self.folder, self.manifest["templates"]["file"])
        try:
            with _open_file(path, self.folder) as f:
                z = np.load(f, allow_pickle=False)
                if not isinstance(z, np.lib.npyio.NpzFile):
                    raise DatasetError(f"{path}: not an .npz archive of templates; fxh-data validate {self.folder} "
                                       "tells more")
                with z:
                    return {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise DatasetError(f"{path}: unreadable ({exc}); fxh-data validate {self.folder} tells more") from None

    # --- pickling (DataLoader workers) ----------------------------------------------------
    # A pickled np.memmap is a copy of the whole mapping, so a worker started by spawn or
    # forkserver would receive every shard read so far. The state sent is the folder and the
    # manifest (and whatever a subclass adds); the receiving process reloads the templates and
    # maps the shards again on first use.
    _REOPENED = ("_maps", "_templates")

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._REOPENED}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._maps = {}
        self._templates = self._load_templates()

    # --- index ----------------------------------------------------------------------------
    def keys(self) -> list[str]:
        """Every sample's key (``F1_41``: subject, sentence id), sorted as in the shards."""
        return list(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: str) -> bool:
        return key in self._records

    def split(self, name: str, preset: str | None = None) -> list[str]:
        """Keys of split ``name`` ('train', 'val', 'test', 'test-A', …) of a preset
        (default: the manifest's ``default_split``, normally 'faceXhubert')."""
        preset = preset or self.manifest["default_split"]
        splits = self.manifest["splits"]
        if preset not in splits or name not in splits[preset]:
            known = ", ".join(f"{p}:{n}" for p in splits for n in splits[p])
            raise DatasetError(f"no split {preset}:{name} in {self.folder} (known: {known})")
        return list(splits[preset][name])

    @property
    def subjects(self) -> list[str]:
        """Subjects with a template, in natural order (F1 … F8, M1 … M6 for BIWI)."""
        return list(self.manifest["subjects"])

    @property
    def emotions(self) -> list[str]:
        """The emotion vocabulary: ``Sample.emotion`` indexes it (BIWI: neutral, expressive)."""
        return emotion_labels(self.manifest)

    @property
    def intensities(self) -> list[int]:
        """The emotion intensities the samples carry, sorted; empty when none does."""
        return emotion_intensities(self.manifest)

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int32 triangles of the shared topology."""
        return self._templates["faces"]

    def template(self, subject: str, raw: bool = False) -> np.ndarray:
        """(V, 3): normalised float32, or (``raw=True``) float64 in the corpus' units, as read."""
        return self._templates[f"{subject}.{'raw' if raw else 'normalised'}"]

    def stats(self, subject: str) -> SubjectStats:
        """The subject's normalisation statistics: ``raw = normalised · scale + mean`` (mean, scale
        (3,) float64, raw units; codetalker also undoes its rotation by π about x)."""
        return self._stats[subject]

    def to_raw(self, subject: str, normalised: np.ndarray, framestats: np.ndarray | None = None) -> np.ndarray:
        """Normalised (T, V, 3) or (V, 3) vertices (a sample or a prediction) → the same shape,
        float64, in the corpus' raw units (BIWI mm). ``framestats``: the sample's (T, 4), codetalker
        recipe only; without it (a prediction) the template's statistics are used."""
        return denormalise(normalised, self._stats[subject], framestats)

    # --- data -----------------------------------------------------------------------------
    def _array(self, shard: str, member: dict) -> np.ndarray:
        mm = self._maps.get(shard)
        if mm is None:
            with _open_file(os.path.join(self.folder, shard), self.folder) as f:
                mm = self._maps[shard] = np.memmap(f, dtype=np.uint8, mode="r")
        dtype = np.dtype(member["dtype"])
        shape = tuple(member["shape"])
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        start = member["data_offset"]
        return mm[start:start + nbytes].view(dtype).reshape(shape)

    def __getitem__(self, key: str | int) -> Sample:
        """The sample with this key, or the i-th in key order; KeyError for an unknown key."""
        if isinstance(key, (int, np.integer)):
            key = self._keys[key]
        rec = self._records.get(key)
        if rec is None:
            raise KeyError(key)
        members = rec["members"]
        template = self.template(rec["subject"])
        if OFFSETS in members:
            verts = self._array(rec["shard"], members[OFFSETS]).astype(np.float32) + template
        else:
            verts = self._array(rec["shard"], members[VERTICES])
        stats = self._array(rec["shard"], members[FRAMESTATS]) if FRAMESTATS in members else None
        audio = self._array(rec["shard"], members[AUDIO])
        start, stop = rec.get("audio_aligned", (0, rec["audio_samples"]))
        return Sample(key, rec["subject"], rec["sentence"], rec["emotion"], verts, audio[start:stop], template, stats,
                      rec, audio, rec.get("intensity"))


def _open_file(path: str, folder: str):
    """A dataset's file opened for reading: a fifo, device or folder in its place is a
    DatasetError (one line), never opened (it could block forever)."""
    try:
        return open_regular(path)
    except InputError as exc:
        raise DatasetError(f"{path}: {exc.message}; fxh-data validate {folder} tells more") from None
