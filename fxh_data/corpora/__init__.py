"""The corpus contract and its one registry.

A corpus is one module, ``fxh_data/corpora/<name>.py`` (or a third-party module registered
through the entry point group ``fxh.corpora``): a subclass of ``Corpus`` decorated with
``@register``. It says what a path of the corpus as distributed is (``classify``), how to decode
one frame, what it looks like on disk (``layout``), its raw units and axes, its frame rates and
its split presets. Corpora whose sequences are listed in index files (VOCASET's pickles, a
table) name those files in ``listing_files`` and stage each part of the listing themselves
through the ``Sink`` the engine hands them. The engine (``fxh_data.prepare.stage``, ``fxh_data.prepare.pipeline``)
knows no corpus by name; the CLI's ``--from`` choices, hints and units come from ``corpora()``.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import sys
import types
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

from fxh_data.errors import InputError, UsageError
from fxh_data.io.names import safe_text
from fxh_data.prepare.splits import SplitPreset

if TYPE_CHECKING:
    from fxh_data.motion.representation import Representation

_SEQ = re.compile(r"^(e?)(\d{2})$")
ENTRY_POINT_GROUP = "fxh.corpora"
MAX_REASON = 300  # characters of a left-out plugin's error that its warning line shows


UNIT_METRES: dict[str, float | None] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "unitless": None}  # metres per unit
_AXIS = re.compile(r"^([+-]?)([xyzXYZ])$")
AXIS_RULE = "an axis such as +y, -z or x"
# The frame the codetalker recipe rotates every face into: y up, looking along +z (FLAME's, VOCASET's;
# BIWI's camera frame, y down and looking along −z, gets CodeTalker's π about x: docs/facts.md §2).
TARGET_UP, TARGET_FRONT = "Y", "Z"


def parse_axis(text: str) -> str | None:
    """``"+y"``, ``"y"``, ``"-Z"`` → ``"Y"``, ``"Y"``, ``"-Z"`` (CorpusSpace's spelling); None for no axis."""
    m = _AXIS.match(text.strip()) if isinstance(text, str) else None
    return None if m is None else ("-" if m[1] == "-" else "") + m[2].upper()


@dataclass(frozen=True)
class CorpusSpace:
    """Where a corpus' raw coordinates put a face: ``unit`` (one of ``UNIT_METRES``) and metres per
    raw unit (None: unitless); ``up``, the raw axis from chin to forehead, and ``front``, the raw
    axis the face looks along (``"-Y"``…)."""

    unit: str
    metres: float | None
    up: str
    front: str

    @classmethod
    def declared(cls, unit: str, up: str, front: str) -> CorpusSpace:
        """The space a user declares (``unit`` m/cm/mm/unitless, axes as ``parse_axis`` reads them);
        ValueError, one line, for an unknown unit or axis, or ``up`` and ``front`` on one line."""
        if unit not in UNIT_METRES:
            raise UsageError(f"units {unit!r}: choose one of {', '.join(UNIT_METRES)}")
        axes = parse_axis(up), parse_axis(front)
        for name, text, axis in (("up", up, axes[0]), ("front", front, axes[1])):
            if axis is None:
                raise UsageError(f"{name} axis {text!r} is not {AXIS_RULE}")
        if axes[0][-1] == axes[1][-1]:
            raise UsageError(f"up {up!r} and front {front!r} lie on one axis: they must be perpendicular")
        return cls(unit, UNIT_METRES[unit], *axes)

    def rotation(self) -> tuple[tuple[int, int], ...]:
        """The rotation taking these axes to ``TARGET_UP``/``TARGET_FRONT`` (y up, front +z), a
        signed permutation: for each target axis x, y, z, (the raw axis it is, its sign).
        BIWI's (−Y up, −Z front) → ((0, 1), (1, −1), (2, −1)), π about x; y up, +z front → the identity."""
        up, front = _signed(self.up), _signed(self.front)
        side = next(a for a in range(3) if a not in (up[0], front[0]))  # up × front, right-handed
        u, f = np.zeros(3), np.zeros(3)
        u[up[0]], f[front[0]] = up[1], front[1]
        return (side, int(np.cross(u, f)[side])), up, front

    def to_json(self) -> dict:
        return {"units": self.unit, "metres": self.metres, "up": self.up, "front": self.front}

    @classmethod
    def from_json(cls, d: dict) -> CorpusSpace:
        return cls.declared(d["units"], d["up"], d["front"])


IDENTITY_ROTATION = ((0, 1), (1, 1), (2, 1))
PI_ABOUT_X = ((0, 1), (1, -1), (2, -1))  # BIWI's camera frame → y up, front +z (CodeTalker's rotation)


def _signed(axis: str) -> tuple[int, int]:
    return "XYZ".index(axis[-1]), -1 if axis.startswith("-") else 1


BIWI_EMOTIONS = ("neutral", "expressive")  # BIWI's emotion labels, in FaceXHuBERT's one-hot order
UNLABELLED_EMOTION = "neutral"  # the label of a sample whose corpus gives it none


@dataclass(frozen=True)
class Identity:
    """What a corpus says about a recording beyond its subject and sequence name: its
    ``sentence`` id, ``emotion`` label and emotion ``intensity`` (each None where not given)."""

    sentence: int | None = None
    emotion: str | None = None
    intensity: int | None = None

    def to_json(self) -> dict:
        return {"sentence": self.sentence, "emotion": self.emotion, "intensity": self.intensity}

    @classmethod
    def from_json(cls, d: dict) -> Identity:
        return cls(d["sentence"], d["emotion"], d["intensity"])


@dataclass(frozen=True)
class SequenceId:
    """One recording: ``subject`` and ``seq``, the sequence name as the corpus gives it. A name in
    BIWI's style ('01'…'40' neutral, 'e01'…'e40' emotional) implies its sentence id and emotion;
    any other name is free and its ``identity`` (the corpus' record) says them. Two ids are equal
    when subject and name are: the identity rides along."""

    subject: str
    seq: str
    identity: Identity | None = field(default=None, compare=False)

    @property
    def biwi_named(self) -> bool:
        return valid_sequence_name(self.seq)

    @property
    def sentence(self) -> int | None:
        """The identity's sentence id; for a BIWI-style name FaceXHuBERT's: 'NN' → NN, 'eNN' → NN + 40."""
        if self.identity is not None:
            return self.identity.sentence
        m = _SEQ.match(self.seq)
        return int(m.group(2)) + (40 if m.group(1) else 0) if self.biwi_named else None

    @property
    def emotion(self) -> str:
        """The emotion label: the identity's; for a BIWI-style name 'neutral' or 'expressive'
        (emotional sequences); else ``UNLABELLED_EMOTION``."""
        if self.identity is not None and self.identity.emotion is not None:
            return self.identity.emotion
        if self.identity is None and self.biwi_named:
            return BIWI_EMOTIONS[self.seq.startswith("e")]
        return UNLABELLED_EMOTION

    @property
    def intensity(self) -> int | None:
        return None if self.identity is None else self.identity.intensity

    @property
    def key(self) -> str:
        """Sample key without dots (webdataset splits keys at the first dot): 'F1_41' (subject,
        sentence id) for a BIWI-style name, 'M003_S_angry_1_001' (subject, 'S_', name) for a free one."""
        if self.biwi_named:
            m = _SEQ.match(self.seq)
            return f"{self.subject}_{int(m.group(2)) + (40 if m.group(1) else 0):02d}"
        return f"{self.subject}_S_{self.seq}"

    @property
    def order(self) -> tuple:
        """Sort key: subject (naturally), then sentence id, then name (naturally)."""
        return natural_key(self.subject), self.sentence or 0, natural_key(self.seq)


_SUBJECT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
SUBJECT_RULE = "letters, digits, '_' and '-', starting with a letter or digit, at most 64"


def valid_subject_name(name: str) -> bool:
    """Subject names become sample keys and shard member names: no dots (webdataset splits keys
    at the first dot), no '/' or '..', no control characters, whatever a pickle or a file name
    says."""
    return bool(_SUBJECT.match(name))


def valid_sequence_name(seq: str) -> bool:
    """A BIWI-style sequence name: '01'…'40' or 'e01'…'e40'."""
    m = _SEQ.match(seq)
    return bool(m) and 1 <= int(m.group(2)) <= 40


def valid_free_sequence_name(seq: str) -> bool:
    """A free sequence name: the rule of subject names (it becomes part of the sample key)."""
    return bool(_SUBJECT.match(seq))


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
    it belongs to, a loose frame's number, a listing file's ``role``, the recording's ``identity``
    where the corpus gives one (a free sequence name needs it) and the ``split`` it puts the
    recording in ('' for none)."""

    kind: str
    subject: str
    seq: str = ""
    frame: int = 0
    role: str = ""
    identity: Identity | None = None
    split: str = ""
    fps: int = 0  # the rate its frames are stored at, where the corpus states one per recording

    @property
    def sequence(self) -> SequenceId:
        return SequenceId(self.subject, self.seq, self.identity)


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
    """What a corpus stages into (``fxh_data.prepare.stage``'s stager); every method raises InputError
    for bad input, which the caller reports against the entry it was staging."""

    def problem(self, source: str, message: str, reason: str, entry: Entry | None = None) -> None: ...

    def ignore(self, label: str) -> None:
        """A file the corpus does not use (counted in the manifest's ``ignored``)."""

    def read_input(self, path: str, label: str) -> bytes:
        """A whole input file, recorded (size, sha256) in the dataset's provenance."""

    def stage_file(self, entry: Entry, label: str, data: bytes) -> None:
        """A file of one of the engine's kinds (SEQUENCE, ARRAY, TEMPLATE, TOPOLOGY, AUDIO…)."""

    def stage_frames(self, entry: Entry, label: str, frames: dict[int, tuple[str, bytes]], container: str) -> None:
        """Frame number → (source, encoded frame), decoded with ``Corpus.decode_frame`` in number
        order; the numbers must be one consecutive run (``fxh_data.corpora.numbering.frame_run``)."""

    def stage_audio_array(self, entry: Entry, label: str, samples: np.ndarray, rate: int) -> None: ...

    def stage_rows(self, entry: Entry, label: str, stack: np.ndarray, stack_path: str, stack_label: str,
                   rows: list[int], first_frame: int | None = None) -> None:
        """A sequence as rows of a memory-mapped (N, V, 3) stack, read in place by stage 2;
        ``first_frame``: the number of the first row's frame, where the listing numbers them."""

    def stage_motion(self, entry: Entry, label: str, motion: np.ndarray, names: tuple[str, ...],
                     representation: Representation) -> None:
        """A sequence of weights or parameters: ``motion`` (T, C) floats at the entry's rate in the
        source's column order, ``names`` the source's C column names in that order,
        ``representation`` what the corpus declares (a weights or parameters
        ``fxh_data.motion.representation.Representation``, its channels in the set's canonical
        order). The engine matches the columns to the channels by name, case aside
        (``fxh_data.motion.channels.order_into``), and checks every value (finite; within the
        declared range): InputError naming ``label`` and the channel otherwise. Stage 2 keeps every
        (source_fps / fps)-th frame and crops to the audio, as for vertices."""


class Corpus:
    """Base of every corpus; subclasses set the class attributes and override what they use."""

    name: ClassVar[str]
    layout: ClassVar[str]  # what the corpus looks like on disk, in one line (help, error hints)
    space: ClassVar[CorpusSpace | None] = None  # raw units and axes, where known
    # The name of its meshes' topology ('biwi', 'flame'), recorded in a vertex dataset's representation;
    # None: unnamed (fxh_data.motion.representation.UNNAMED_TOPOLOGY)
    topology: ClassVar[str | None] = None
    source_fps: ClassVar[int] = 25  # the rate its scans are stored at
    default_fps: ClassVar[int] = 25  # the rate recipes train at (every (source_fps // fps)-th frame is kept)
    # The split presets of its samples (fxh_data.prepare.splits: BIWI's, VOCA's, or its own rules).
    split_presets: ClassVar[tuple[SplitPreset, ...]] = ()
    listing_files: ClassVar[dict[str, str]] = {}  # role → file name: the files a listing needs together
    # Its emotion vocabulary, the conditioning one-hot's order; None: the labels its samples carry, sorted.
    emotions: ClassVar[tuple[str, ...] | None] = BIWI_EMOTIONS

    def classify(self, path: str) -> Entry | Unknown | None:
        """What ``path`` (relative, '/'-separated) is; None for files the corpus does not use."""
        raise NotImplementedError

    def frame_number(self, member: str) -> int | None:
        """Frame number of a member inside a sequence archive; None if it is not a frame."""
        return None

    def declared_spaces(self, sources: list[str]) -> dict[str, dict[str, str]]:
        """What the sources declare of each subject's space (a table's units, up and front
        columns): subject → {"units"/"up"/"front": the cell}, only the cells given; {}: none."""
        return {}

    def source_rate(self, sources: list[str]) -> int | None:
        """The rate the scans in ``sources`` are stored at, where the sources state it (a table's
        fps column); None: ``source_fps``."""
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
_loaded = False  # every corpus module and plugin has been tried: the registry is final


def register(cls: type[Corpus]) -> type[Corpus]:
    """Class decorator: make ``cls`` a corpus of ``prepare --from``, under ``cls.name``. ValueError
    for a name that is no lower-case word or is taken by another corpus, a missing ``layout``, a
    frame rate that is no integer ≥ 1 or split presets that are not ``SplitPreset``s (what the
    CLI's help and prepare need of every corpus)."""
    if not re.fullmatch(r"[a-z][a-z0-9_-]*", getattr(cls, "name", "") or ""):
        raise ValueError(f"corpus {cls.__qualname__}: name {getattr(cls, 'name', None)!r} is not a lower-case word")
    known = _REGISTRY.get(cls.name)
    if known is not None and type(known) is not cls:
        raise ValueError(f"corpus name {cls.name!r} is taken by {type(known).__module__}")
    if not isinstance(getattr(cls, "layout", None), str):
        raise ValueError(f"corpus {cls.name!r}: no layout (one line saying what the corpus looks like on disk)")
    for rate in ("source_fps", "default_fps"):
        value = getattr(cls, rate)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"corpus {cls.name!r}: {rate} {value!r} is not an integer ≥ 1")
    if not isinstance(cls.split_presets, tuple) or not all(isinstance(p, SplitPreset) for p in cls.split_presets):
        raise ValueError(f"corpus {cls.name!r}: split_presets {cls.split_presets!r} is not a tuple of "
                         "fxh_data.prepare.splits.SplitPreset")
    _REGISTRY[cls.name] = cls()
    return cls


def _load() -> None:
    """Import every corpus module of this package (one that fails is fxh's own bug: it raises, and
    the next call tries again), then each entry point of ``fxh.corpora`` on its own (each names a
    module that registers its corpus, or a ``Corpus`` subclass). A plugin that fails (its import
    raises, it names a missing module, its corpus' name is taken or no word) is left out: what it
    registered is taken back, and one line on stderr names it and its distribution, once. Every
    call then sees the same registry: all of it but the plugins left out."""
    global _loaded
    if _loaded:
        return
    for info in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{info.name}")
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        before = dict(_REGISTRY)
        try:
            _load_plugin(ep)
        except (Exception, SystemExit) as exc:  # a plugin's sys.exit() must not end every command
            _REGISTRY.clear()
            _REGISTRY.update(before)
            print(_left_out(ep, exc), file=sys.stderr)
    _loaded = True


def _load_plugin(ep: EntryPoint) -> None:
    obj = ep.load()
    if isinstance(obj, type) and issubclass(obj, Corpus):
        register(obj)  # (again, where its module registered it on import: the same class)
    elif not isinstance(obj, types.ModuleType):
        raise ValueError(f"{ep.value} is {type(obj).__name__}, neither a Corpus subclass nor a module")


def _left_out(ep: EntryPoint, exc: BaseException) -> str:
    """The warning line for a plugin that could not be loaded."""
    dist = getattr(ep, "dist", None)
    where = f"distribution {dist.name} ({dist.version})" if dist is not None else "an unknown distribution"
    reason = f"{type(exc).__name__}: {exc}"
    if len(reason) > MAX_REASON:
        reason = reason[:MAX_REASON] + " …"
    return safe_text(f"fxh: corpus plugin {ep.name} from {where} left out: {reason}")


def corpora() -> dict[str, Corpus]:
    """Every registered corpus, by name, sorted."""
    _load()
    return dict(sorted(_REGISTRY.items()))


def get_corpus(name: str) -> Corpus:
    known = corpora()
    if name not in known:
        raise UsageError(f"unknown corpus {name!r}; choose one of {', '.join(known)}")
    return known[name]


def natural_key(text: str) -> tuple:
    """'M10' after 'M9'."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))

