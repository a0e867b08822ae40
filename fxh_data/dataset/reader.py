"""Map-style reader of a prepared dataset: numpy only, random access by key, zero copies.

Each shard is memory-mapped once; a sample's arrays are views into it at the manifest's
``data_offset``, so reading a sample costs page faults on the bytes actually touched.

>>> ds = PreparedDataset("prepared/")
>>> s = ds["F1_41"]
>>> s.vertices.shape, s.audio.shape        # (T, V, 3) float32 normalised, (floor(T·16000/fps),) float32 16 kHz
>>> s.motion                               # None; (T, C) float32 for a dataset of weights or parameters
>>> s.audio_full.shape                     # (N,): the whole recording, of which s.audio is the aligned span
>>> ds.split("train")                      # keys of the default preset's train split
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass

import numpy as np

from fxh_data.dataset.manifest import MANIFEST, FileId, file_id, load_manifest
from fxh_data.dataset.records import Manifest, Member, SampleRecord
from fxh_data.dataset.remote import local_folder
from fxh_data.dataset.shards import AUDIO, FRAMESTATS, OFFSETS, VERTICES
from fxh_data.errors import DatasetError
from fxh_data.io.archive import file_kind
from fxh_data.motion.representation import MOTION, WEIGHTS
from fxh_data.prepare.normalize import SubjectStats, denormalise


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
    # (T, V, 3) float32, normalised units (read-only view unless float16-encoded); None for weights or parameters
    vertices: np.ndarray | None
    # (floor(T·16000/fps),) float32 (T·640 at 25 fps), 16 kHz mono, as decoded (not standardised): the span
    # aligned with the frames
    audio: np.ndarray
    # (V, 3) float32, the subject's normalised template; zeros (C,) for weights or parameters
    template: np.ndarray
    framestats: np.ndarray | None  # (T, 4) float64, codetalker recipe only
    meta: SampleRecord  # the manifest's record
    # (N,) float32: the whole recording (the aligned span is its first samples); = audio for datasets of schema 1
    audio_full: np.ndarray
    intensity: int | None = None  # the emotion's intensity, where the corpus gives one
    # (T, C) float32 weights or parameters in the order of ``PreparedDataset.manifest.motion.channels``
    # (read-only view); None for vertices
    motion: np.ndarray | None = None


DECODE_WITH = {WEIGHTS: "--rig RIG"}  # fxh-data decode's option for each channel kind; FLAME parameters otherwise
DECODE_FLAME = "--flame MODEL.pkl"


def require_vertices(dataset: PreparedDataset | Manifest, what: str) -> None:
    """Nothing for a dataset of vertices; for one of weights or FLAME parameters a DatasetError,
    one line naming the dataset, what it holds, that ``what`` (the command or method: 'preview',
    'PreparedDataset.template()') needs vertices, and the decode command that makes them. The one
    check every vertex-only path makes."""
    m = dataset if isinstance(dataset, Manifest) else dataset.manifest
    rep = m.motion
    if rep.is_vertices:
        return
    folder = m.folder if isinstance(dataset, Manifest) else dataset.folder
    raise DatasetError(f"{folder} holds {rep.describe()}; {what} needs vertices: decode it to vertices first: "
                       f"fxh-data decode {folder} {DECODE_WITH.get(rep.kind, DECODE_FLAME)} -o OUT")


def _path_id(path: str) -> FileId | None:
    try:
        return file_id(os.stat(path))
    except (FileNotFoundError, NotADirectoryError):
        return None


def _folder_text(folder: object) -> str:
    """``folder`` as a str (a path, os.PathLike, or a URL); DatasetError for anything else."""
    if isinstance(folder, os.PathLike):
        folder = os.fspath(folder)
    if not isinstance(folder, str):
        raise DatasetError(f"PreparedDataset: a dataset is a folder (str or os.PathLike) or a URL, not "
                           f"{type(folder).__name__}")
    return folder


class PreparedDataset:
    """A prepared dataset folder: ``ds[key]`` or ``ds[i]`` (in key order) is a ``Sample``
    (``sample(key)``); ``records`` and ``record(key)`` are the samples' manifest records, read
    without touching a shard.

    Opening reads ``manifest.json`` (checked against its schema unless ``check_schema=False``;
    or takes the ``Manifest`` that ``load_manifest`` read, with the folder it names) and
    ``templates.npz``; shards are memory-mapped on first use. A missing or unreadable manifest or
    templates file raises ``DatasetError`` (one line). It does not verify checksums of a local
    folder: that is ``fxh_data.dataset.validate.validate``. A URL (``https://…``, ``s3://…``) is first
    streamed into a verified local cache (``fxh_data.dataset.remote.local_folder``); ``folder`` is then
    the cache folder. A dataset pickles to its folder and manifest, never the shards' bytes, so it
    can be sent to DataLoader workers under any start method (spawn, forkserver, fork).

    A reader never mixes two builds of a folder (``prepare --force`` rebuilding it while a
    training job reads it). Opening notes each shard's and the templates' identity (device,
    inode, size, mtime in ns: one ``stat`` each); a shard is mapped through a descriptor whose
    ``fstat`` must match, and a mapped shard stays the file that was opened (prepare replaces
    files, it never writes into one). A copy in another process (a DataLoader worker) checks the
    same identities. A file that changed raises ``DatasetError``: "FOLDER changed since it was
    opened (rebuilt by prepare?): reopen it"; samples of shards mapped before the change still
    read the build that was opened."""

    def __init__(self, folder: str | os.PathLike | Manifest, check_schema: bool = True) -> None:
        if isinstance(folder, Manifest):
            if folder.folder is None:
                raise DatasetError("PreparedDataset: a Manifest opens the folder load_manifest read it from; this "
                                   "one was not read from a folder")
            self.folder, self.manifest = folder.folder, folder
        else:
            self.folder = local_folder(_folder_text(folder))
            if os.path.exists(self.folder) and not os.path.isdir(self.folder):
                raise DatasetError(f"{self.folder}: not a folder; a dataset is the folder fxh-data prepare wrote")
            self.manifest = load_manifest(self.folder, check_schema)
        self._records = {r.key: r for r in self.manifest.samples}
        self._keys = [r.key for r in self.manifest.samples]
        self._maps: dict[str, np.memmap] = {}
        self._sizes = {sh.name: sh.size for sh in self.manifest.shards}
        self._pins = {name: _path_id(os.path.join(self.folder, name)) for name in self._sizes}
        self._templates_pin: FileId | None = None
        self._templates: dict[str, np.ndarray] | None = self._load_templates()
        self._stats = {s: SubjectStats.from_json(d) for s, d in self.manifest.normalisation.subjects.items()}
        # prepare removes the manifest before any other file of a rebuild and writes it last: the
        # manifest file read still there once the shards are noted means they are of its build
        if _path_id(os.path.join(self.folder, MANIFEST)) != self.manifest.file_id:
            raise self._changed()

    def _changed(self) -> DatasetError:
        return DatasetError(f"{self.folder} changed since it was opened (rebuilt by prepare?): reopen it")

    def _open(self, path: str, pin: FileId | None) -> int:
        """A descriptor of the regular file ``path``, checked to be the one ``pin`` names (any
        regular file when ``pin`` is None: the first reading, which notes it). It is looked at
        before it is opened: a FIFO or device in its place is never opened (O_NONBLOCK for one
        swapped in between)."""
        try:
            before = os.stat(path)
            if pin is not None and file_id(before) != pin:
                raise self._changed()
            if not stat.S_ISREG(before.st_mode):
                raise DatasetError(f"{path}: {file_kind(path) or 'special file'}, not read; fxh-data validate "
                                   f"{self.folder} tells more")
            fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        except (FileNotFoundError, NotADirectoryError):
            if pin is None:
                raise DatasetError(f"{path}: missing; fxh-data validate {self.folder} tells more") from None
            raise self._changed() from None
        if file_id(os.fstat(fd)) != file_id(before):
            os.close(fd)
            raise self._changed()
        return fd

    def _load_templates(self) -> dict[str, np.ndarray]:
        path = os.path.join(self.folder, self.manifest.templates.file)
        with os.fdopen(self._open(path, self._templates_pin), "rb") as f:
            self._templates_pin = file_id(os.fstat(f.fileno()))
            try:
                z = np.load(f, allow_pickle=False)
            except (OSError, ValueError, EOFError) as exc:
                raise DatasetError(f"{path}: unreadable ({exc}); fxh-data validate {self.folder} tells more") from None
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise DatasetError(f"{path}: not an .npz archive of templates; fxh-data validate {self.folder} "
                                   "tells more")
            with z:
                return {k: z[k] for k in z.files}

    @property
    def _arrays(self) -> dict[str, np.ndarray]:
        """The templates file's arrays (read again, checked, in a process this dataset was sent to)."""
        if self._templates is None:
            self._templates = self._load_templates()
        return self._templates

    # --- pickling (DataLoader workers) ----------------------------------------------------
    # A pickled np.memmap is a copy of the whole mapping, so a worker started by spawn or
    # forkserver would receive every shard read so far. The state sent is the folder, the
    # manifest and the identities noted at opening (and whatever a subclass adds); the receiving
    # process reads the templates and maps the shards again on first use, checking them.
    _REOPENED = ("_maps", "_templates")

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._REOPENED}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._maps = {}
        self._templates = None

    # --- index ----------------------------------------------------------------------------
    def keys(self) -> list[str]:
        """Every sample's key (``F1_41``: subject, sentence id), sorted as in the shards."""
        return list(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: str) -> bool:
        return key in self._records

    @property
    def records(self) -> tuple[SampleRecord, ...]:
        """Every sample's manifest record, in key order (as ``keys``)."""
        return self.manifest.samples

    def record(self, key: str) -> SampleRecord:
        """The manifest's record of the sample ``key`` (subject, frames, emotion…), read without
        touching its shard; KeyError for an unknown key."""
        return self._records[key]

    def split(self, name: str, preset: str | None = None) -> list[str]:
        """Keys of split ``name`` ('train', 'val', 'test', 'test-A', …) of a preset
        (default: the manifest's ``default_split``, normally 'faceXhubert')."""
        preset = preset or self.manifest.default_split
        splits = self.manifest.splits
        if not splits:
            raise DatasetError(f"no split {name!r} in {self.folder}: its corpus assigned no splits (every sample is "
                               "in keys())")
        if preset not in splits or name not in splits[preset]:
            known = ", ".join(f"{p}:{n}" for p in splits for n in splits[p])
            raise DatasetError(f"no split {preset}:{name} in {self.folder} (known: {known})")
        return list(splits[preset][name])

    @property
    def subjects(self) -> list[str]:
        """Subjects with a template, in natural order (F1 … F8, M1 … M6 for BIWI)."""
        return list(self.manifest.subjects)

    @property
    def emotions(self) -> list[str]:
        """The emotion vocabulary: ``Sample.emotion`` indexes it (BIWI: neutral, expressive)."""
        return list(self.manifest.emotion_labels)

    @property
    def intensities(self) -> list[int]:
        """The emotion intensities the samples carry, sorted; empty when none does."""
        return list(self.manifest.emotion_intensities)

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int32 triangles of the shared topology (DatasetError for weights or parameters)."""
        require_vertices(self, "PreparedDataset.faces")
        return self._arrays["faces"]

    @property
    def regions(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lip, upper-face) vertex indices (int64, into the dataset's vertices) recorded by
        ``prepare --regions``; None for a dataset made without them. DatasetError (one line) for
        a record whose arrays templates.npz lacks or that do not fit the topology."""
        rec = self.manifest.regions
        if rec is None:
            return None
        out = []
        for region in (rec.lve, rec.fdd):
            a = self._arrays.get(region.array)
            if (a is None or a.ndim != 1 or len(a) != region.vertices or a.dtype.kind not in "iu"
                    or (len(a) and not 0 <= int(a.min()) <= int(a.max()) < self.manifest.vertices)):
                raise DatasetError(f"{self.folder}: templates.npz's {region.array} is missing or not "
                                   f"{region.vertices} vertex indices below {self.manifest.vertices}; "
                                   f"fxh-data validate {self.folder}")
            out.append(a.astype(np.int64))
        return out[0], out[1]

    def template(self, subject: str, raw: bool = False) -> np.ndarray:
        """(V, 3): normalised float32, or (``raw=True``) float64 in the corpus' units, as read.
        DatasetError (one line) for a dataset of weights or parameters, which has no template mesh."""
        require_vertices(self, "PreparedDataset.template()")
        return self._arrays[f"{self._subject(subject)}.{'raw' if raw else 'normalised'}"]

    def shape(self, subject: str) -> np.ndarray | None:
        """The subject's (S,) float32 FLAME shape coefficients, for a dataset of FLAME parameters
        that keeps them (``manifest.motion.shape`` S > 0); None otherwise."""
        if subject not in self.manifest.subjects:
            raise DatasetError(f"no subject {subject!r} in {self.folder} (subjects: {', '.join(self.subjects)})")
        if not self.manifest.motion.shape:
            return None
        return self._arrays[f"{subject}.shape"]

    def stats(self, subject: str) -> SubjectStats:
        """The subject's normalisation statistics: ``raw = normalised · scale + mean`` (mean, scale
        (3,) float64, raw units; codetalker also undoes its rotation by π about x). DatasetError
        (one line) for a dataset of weights or parameters, which is not normalised."""
        require_vertices(self, "PreparedDataset.stats()")
        return self._stats[self._subject(subject)]

    def _subject(self, subject: str) -> str:
        if subject not in self._stats:
            raise DatasetError(f"no subject {subject!r} in {self.folder} (subjects: {', '.join(self.subjects)})")
        return subject

    def to_raw(self, subject: str, normalised: np.ndarray, framestats: np.ndarray | None = None) -> np.ndarray:
        """Normalised (T, V, 3) or (V, 3) vertices (a sample or a prediction) → the same shape,
        float64, in the corpus' raw units (BIWI mm). ``framestats``: the sample's (T, 4), codetalker
        recipe only; without it (a prediction) the template's statistics are used. DatasetError
        (one line) for a dataset of weights or parameters."""
        require_vertices(self, "PreparedDataset.to_raw()")
        return denormalise(normalised, self.stats(subject), framestats)

    # --- data -----------------------------------------------------------------------------
    def _map(self, shard: str) -> np.memmap:
        """The shard's bytes, mapped through a descriptor checked against what opening noted (the
        mapping keeps that file, whatever later replaces it under its name)."""
        path = os.path.join(self.folder, shard)
        if shard not in self._pins:
            raise DatasetError(f"{path}: not a shard the manifest lists; fxh-data validate {self.folder} tells more")
        pin = self._pins[shard]
        if pin is None:  # missing or no regular file when opened: which, if it still is; else it changed
            os.close(self._open(path, None))
            raise self._changed()
        with os.fdopen(self._open(path, pin), "rb") as f:
            if pin[2] != self._sizes[shard]:
                raise DatasetError(f"{path}: {pin[2]} bytes, the manifest says {self._sizes[shard]}; fxh-data "
                                   f"validate {self.folder} tells more")
            return np.memmap(f, dtype=np.uint8, mode="r")

    def _array(self, shard: str, member: Member) -> np.ndarray:
        mm = self._maps.get(shard)
        if mm is None:
            mm = self._maps[shard] = self._map(shard)
        dtype = np.dtype(member.dtype)
        shape = member.shape
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        start = member.data_offset
        return mm[start:start + nbytes].view(dtype).reshape(shape)

    def __getitem__(self, key: str | int) -> Sample:
        """The sample with this key, or the i-th in key order; KeyError for an unknown key,
        IndexError for a position out of range, DatasetError for anything else (a bool, a float)."""
        if isinstance(key, (int, np.integer)) and not isinstance(key, (bool, np.bool_)):
            if not -len(self._keys) <= key < len(self._keys):
                raise IndexError(f"sample {key} of {self.folder}, which holds {len(self._keys)}")
            key = self._keys[key]
        elif not isinstance(key, str):
            raise DatasetError(f"{self.folder}: a sample is looked up by its key (str) or its position (int), "
                               f"not {type(key).__name__}")
        return self.sample(key)

    def sample(self, key: str) -> Sample:
        """The sample ``key``: its arrays, read from its shard (mapped on first use); KeyError for
        an unknown key, DatasetError (one line) for a shard that is missing, changed or damaged."""
        rec = self._records.get(key)
        if rec is None:
            raise KeyError(key)
        members = rec.members
        audio = self._array(rec.shard, members[AUDIO])
        start, stop = rec.audio_aligned or (0, rec.audio_samples)
        if MOTION in members:
            motion = self._array(rec.shard, members[MOTION])
            return Sample(key, rec.subject, rec.sentence, rec.emotion, None, audio[start:stop],
                          np.zeros(motion.shape[1], np.float32), None, rec, audio, rec.intensity, motion)
        template = self.template(rec.subject)
        if OFFSETS in members:
            verts = self._array(rec.shard, members[OFFSETS]).astype(np.float32) + template
        else:
            verts = self._array(rec.shard, members[VERTICES])
        stats = self._array(rec.shard, members[FRAMESTATS]) if FRAMESTATS in members else None
        return Sample(key, rec.subject, rec.sentence, rec.emotion, verts, audio[start:stop], template, stats, rec,
                      audio, rec.intensity)
