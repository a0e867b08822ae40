"""The corpus contract and its one registry.

A corpus is one module, ``fxh_data/corpora/<name>.py`` (or a third-party module registered
through the entry point group ``fxh.corpora``): a subclass of ``Corpus`` decorated with
``@register``. It says what a path of the corpus as distributed is (``classify``), how to decode
one frame, what it looks like on disk (``layout``), its raw units and axes, its frame rates and
its split presets. Corpora whose sequences are listed in index files (VOCASET's pickles, a
table) name those files in ``listing_files`` and stage each part of the listing themselves
through the ``Sink`` the engine hands them. The engine (``fxh_data.stage``, ``fxh_data.prepare``)
knows no corpus by name; the CLI's ``--from`` choices, hints and units come from ``corpora()``.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from ..errors import InputError

_SEQ = re.compile(r"^(e?)(\d{2})$")
ENTRY_POINT_GROUP = "fxh.corpora"


@dataclass(frozen=True)
class CorpusSpace:
    """Where a corpus' raw coordinates put a face: ``unit`` and metres per raw unit; ``up``, the
    raw axis from chin to forehead, and ``front``, the raw axis the face looks along (``"-Y"``…)."""

    unit: str
    metres: float
    up: str
    front: str


@dataclass(frozen=True, order=True)
class SequenceId:
    """One recording: ``seq`` as the corpus names it ('01'…'40' neutral, 'e01'…'e40' emotional)."""

    subject: str
    seq: str

    @property
    def sentence(self) -> int:
        """FaceXHuBERT's sentence id: 'NN' → NN, 'eNN' → NN + 40 (1…80)."""
        m = _SEQ.match(self.seq)
        return int(m.group(2)) + (40 if m.group(1) else 0)

    @property
    def emotion(self) -> int:
        """0 neutral, 1 expressive (emotional sequences)."""
        return 1 if self.seq.startswith("e") else 0

    @property
    def key(self) -> str:
        """Sample key without dots, e.g. 'F1_41' (webdataset splits keys at the first dot)."""
        return f"{self.subject}_{self.sentence:02d}"


_SUBJECT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
SUBJECT_RULE = "letters, digits, '_' and '-', starting with a letter or digit, at most 64"


def valid_subject_name(name: str) -> bool:
    """Subject names become sample keys and shard member names: no dots (webdataset splits keys
    at the first dot), no '/' or '..', no control characters, whatever a pickle or a file name
    says."""
    return bool(_SUBJECT.match(name))


def valid_sequence_name(seq: str) -> bool:
    m = _SEQ.match(seq)
    return bool(m) and 1 <= int(m.group(2)) <= 40


# Entry kinds the engine stages itself; LISTING and OWN entries are read by the corpus.
SEQUENCE = "sequence"  # an archive of one sequence's frames
FRAME = "frame"  # one loose frame file (of a folder of frames)
ARRAY = "array"  # a whole sequence as one .npy, (T, 3V) or (T, V, 3)
TEMPLATE = "template"  # one subject's template mesh
TEMPLATES = "templates"  # a pickle of {subject: (V, 3)}, read through the restricted unpickler
TOPOLOGY = "topology"  # a mesh whose faces serve templates without any
AUDIO = "audio"  # one sequence's audio file
LISTING = "listing"  # one of the files of ``Corpus.listing_files``: staged by ``Corpus.stage_listing``
OWN = "own"  # a file only the corpus can read: staged by ``Corpus.stage_own``


@dataclass(frozen=True)
class Entry:
    """What a path in the corpus is: ``kind`` (one of the kinds above), the subject and sequence
    it belongs to, a loose frame's number, and a listing file's ``role``."""

    kind: str
    subject: str
    seq: str = ""
    frame: int = 0
    role: str = ""

    @property
    def sequence(self) -> SequenceId:
        return SequenceId(self.subject, self.seq)


@dataclass(frozen=True)
class Unknown:
    """A path shaped like a corpus entry whose subject or sequence name is not known."""

    message: str


@dataclass(frozen=True)
class ListingPart:
    """One task's share of a listing: ``name`` (e.g. a subject), ``size`` (bytes, for progress
    bars only) and the other input files it reads, as (path, label) (their size and time stamp
    are part of the task's identity, so that a changed one is read again on resume)."""

    name: str
    size: int
    reads: tuple[tuple[str, str], ...] = ()


class Sink(Protocol):
    """What a corpus stages into (``fxh_data.stage``'s stager); every method raises InputError
    for bad input, which the caller reports against the entry it was staging."""

    def problem(self, source: str, message: str, reason: str, entry: Entry | None = None) -> None: ...

    def stage_file(self, entry: Entry, label: str, data: bytes) -> None:
        """A file of one of the engine's kinds (SEQUENCE, ARRAY, TEMPLATE, TOPOLOGY, AUDIO…)."""

    def stage_frames(self, entry: Entry, label: str, frames: dict[int, tuple[str, bytes]], container: str) -> None:
        """Frame number → (source, encoded frame), decoded with ``Corpus.decode_frame``."""

    def stage_audio_array(self, entry: Entry, label: str, samples: np.ndarray, rate: int) -> None: ...

    def stage_rows(self, entry: Entry, label: str, stack: np.ndarray, stack_path: str, stack_label: str,
                   rows: list[int]) -> None:
        """A sequence as rows of a memory-mapped (N, V, 3) stack, read in place by stage 2."""


class Corpus:
    """Base of every corpus; subclasses set the class attributes and override what they use."""

    name: ClassVar[str]
    layout: ClassVar[str]  # what the corpus looks like on disk, in one line (help, error hints)
    space: ClassVar[CorpusSpace | None] = None  # raw units and axes, where known
    source_fps: ClassVar[int] = 25  # the rate its scans are stored at
    default_fps: ClassVar[int] = 25  # the rate recipes train at (every (source_fps // fps)-th frame is kept)
    split_presets: ClassVar[tuple[str, ...]] = ()  # fxh_data.splits presets that apply to its samples
    listing_files: ClassVar[dict[str, str]] = {}  # role → file name: the files a listing needs together

    def classify(self, path: str) -> Entry | Unknown | None:
        """What ``path`` (relative, '/'-separated) is; None for files the corpus does not use."""
        raise NotImplementedError

    def frame_number(self, member: str) -> int | None:
        """Frame number of a member inside a sequence archive; None if it is not a frame."""
        return None

    def decode_frame(self, data: bytes, source: str) -> np.ndarray:
        """One frame → (V, 3) float32, raw units."""
        raise InputError(source, f"the {self.name} corpus has no frame files", "unreadable")

    def listing_parts(self, files: dict[str, tuple[str, str]]) -> list[ListingPart]:
        """The parts a listing's files ({role: (path, label)}) are staged in, one task each."""
        raise NotImplementedError

    def stage_listing(self, part: str, files: dict[str, tuple[str, str]], sink: Sink) -> None:
        """Stage one part of a listing."""
        raise NotImplementedError

    def stage_own(self, entry: Entry, label: str, data: bytes, sink: Sink) -> None:
        """Stage an OWN entry."""
        raise NotImplementedError

    @property
    def raw_units(self) -> str:
        return "raw units" if self.space is None else self.space.unit


_REGISTRY: dict[str, Corpus] = {}
_loaded = False


def register(cls: type[Corpus]) -> type[Corpus]:
    """Class decorator: make ``cls`` a corpus of ``prepare --from``, under ``cls.name``."""
    if not re.fullmatch(r"[a-z][a-z0-9_-]*", getattr(cls, "name", "") or ""):
        raise ValueError(f"corpus {cls.__qualname__}: name {getattr(cls, 'name', None)!r} is not a lower-case word")
    known = _REGISTRY.get(cls.name)
    if known is not None and type(known) is not cls:
        raise ValueError(f"corpus name {cls.name!r} is taken by {type(known).__module__}")
    _REGISTRY[cls.name] = cls()
    return cls


def _load() -> None:
    """Import every corpus module of this package, then the entry points of ``fxh.corpora``
    (each names a module that registers its corpus, or a ``Corpus`` subclass)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for info in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{info.name}")
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        obj = ep.load()
        if isinstance(obj, type) and issubclass(obj, Corpus) and obj.name not in _REGISTRY:
            register(obj)


def corpora() -> dict[str, Corpus]:
    """Every registered corpus, by name, sorted."""
    _load()
    return dict(sorted(_REGISTRY.items()))


def get_corpus(name: str) -> Corpus:
    known = corpora()
    if name not in known:
        raise ValueError(f"unknown corpus {name!r}; choose one of {', '.join(known)}")
    return known[name]


def natural_key(text: str) -> tuple:
    """'M10' after 'M9'."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))

