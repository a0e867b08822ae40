"""The typed records that pass between the stages of ``prepare`` and into the manifest.

Staging (``fxh_data.prepare.stage``) writes one ``StagedTask`` marker per task; planning
(``fxh_data.prepare.plan``) turns its staged scans, audio and templates into ``PlannedSample`` values
and ``Skipped`` / ``Rejected`` report entries; writing a shard yields a ``WrittenShard`` with one
``SampleRecord`` (the manifest's record of a sample) per sample, and a ``SampleMeta`` is the
sample's ``<key>.json`` shard member. ``validate`` reads the manifest back into the same records.

Each record's ``to_json`` is the one place its JSON field names are written, and its
``from_json`` the one place they are read. ``from_json`` trusts nothing: a missing or mistyped
field raises ``DatasetError`` naming the record and the field, in one line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from fxh_data.corpora import Identity, SequenceId
from fxh_data.errors import DatasetError
from fxh_data.prepare.align import Alignment

R = TypeVar("R")

# How a staged scan's frames are stored, in the order planning prefers one of two copies of the
# same sequence (a lossless archive of frames first, rows of a stack read in place last).
CONTAINERS = ("tar", "tgz", "frames", "array", "rows")
ROWS = "rows"  # rows of a frame stack, read in place by stage 2: there is no staged copy to remove


# --- reading JSON without trusting it ----------------------------------------------------------
_JSON_TYPES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
               dict: "an object", type(None): "null"}


def _json_type(value: object) -> str:
    return _JSON_TYPES.get(type(value), type(value).__name__)


class _Fields:
    """Typed access to the fields of one JSON object; ``what`` names the record in messages."""

    def __init__(self, obj: object, what: str) -> None:
        if not isinstance(obj, dict):
            raise DatasetError(f"{what}: {_json_type(obj)}, expected an object")
        self.obj = obj
        self.what = what

    def _get(self, name: str, ok: Callable[[object], bool], expected: str, optional: bool) -> Any:
        if name not in self.obj:
            if optional:
                return None
            raise DatasetError(f"{self.what}: field {name!r} is missing")
        value = self.obj[name]
        if value is None and optional:
            return None
        if not ok(value):
            raise DatasetError(f"{self.what}: field {name!r} is {_json_type(value)}, expected {expected}")
        return value

    def text(self, name: str, optional: bool = False) -> Any:
        return self._get(name, lambda v: isinstance(v, str), "a string", optional)

    def integer(self, name: str, optional: bool = False) -> Any:
        return self._get(name, _is_int, "an integer", optional)

    def number(self, name: str, optional: bool = False) -> Any:
        # kept as given (an int stays an int): re-serialising gives the same bytes
        return self._get(name, lambda v: _is_int(v) or isinstance(v, float), "a number", optional)

    def flag(self, name: str) -> bool:
        return self._get(name, lambda v: isinstance(v, bool), "a boolean", False)

    def integers(self, name: str, length: int | None = None, optional: bool = False) -> Any:
        expected = "an array of integers" if length is None else f"an array of {length} integers"
        value = self._get(name, lambda v: isinstance(v, list) and all(map(_is_int, v))
                          and (length is None or len(v) == length), expected, optional)
        return None if value is None else tuple(value)

    def texts(self, name: str) -> tuple[str, ...]:
        return tuple(self._get(name, lambda v: isinstance(v, list) and all(isinstance(s, str) for s in v),
                               "an array of strings", False))

    def one_of(self, name: str, choices: tuple[str, ...]) -> str:
        value = self.text(name)
        if value not in choices:
            raise DatasetError(f"{self.what}: field {name!r} is {value!r}, expected one of {', '.join(choices)}")
        return value

    def record(self, name: str, parse: Callable[[object, str], R]) -> R:
        return parse(self._get(name, lambda v: True, "", False), f"{self.what}.{name}")

    def records(self, name: str, parse: Callable[[object, str], R]) -> list[R]:
        items = self._get(name, lambda v: isinstance(v, list), "an array", False)
        return [parse(item, f"{self.what}.{name}[{i}]") for i, item in enumerate(items)]


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _identity(obj: object, what: str) -> Identity:
    f = _Fields(obj, what)
    return Identity(f.integer("sentence", optional=True), f.text("emotion", optional=True),
                    f.integer("intensity", optional=True))


def _sequence_json(seq: SequenceId) -> dict:
    out: dict = {"subject": seq.subject, "seq": seq.seq}
    if seq.identity is not None:
        out["identity"] = seq.identity.to_json()
    return out


def _sequence(f: _Fields) -> SequenceId:
    identity = f.obj.get("identity")
    return SequenceId(f.text("subject"), f.text("seq"), None if identity is None else f.record("identity", _identity))


# --- the report ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rejected:
    """An input (file, archive member, listing row) that was not used: the manifest's
    ``rejected`` entries, and the problems planning weighs before it skips a sequence."""

    source: str  # the input, as labels name it (fxh_data.prepare.stage.source_labels)
    reason: str  # a short code of the manifest schema's ``reasoned.reason``
    message: str

    def to_json(self) -> dict:
        return {"source": self.source, "reason": self.reason, "message": self.message}

    @classmethod
    def from_json(cls, obj: object, what: str = "rejected entry") -> Rejected:
        f = _Fields(obj, what)
        return cls(f.text("source"), f.text("reason"), f.text("message"))


@dataclass(frozen=True)
class Skipped:
    """A sequence of the corpus that was not written, and why: the manifest's ``skipped`` entries."""

    key: str
    subject: str
    sequence: str
    reason: str
    message: str
    source: str  # the input that explains it

    def to_json(self) -> dict:
        return {"key": self.key, "subject": self.subject, "sequence": self.sequence, "reason": self.reason,
                "message": self.message, "source": self.source}

    @classmethod
    def from_json(cls, obj: object, what: str = "skipped entry") -> Skipped:
        f = _Fields(obj, what)
        return cls(f.text("key"), f.text("subject"), f.text("sequence"), f.text("reason"), f.text("message"),
                   f.text("source"))


@dataclass(frozen=True)
class Ignored:
    """Files of one source that the corpus does not use: how many, and the first few names."""

    source: str
    count: int
    examples: tuple[str, ...]

    def to_json(self) -> dict:
        return {"source": self.source, "count": self.count, "examples": list(self.examples)}

    @classmethod
    def from_json(cls, obj: object, what: str = "ignored entry") -> Ignored:
        f = _Fields(obj, what)
        return cls(f.text("source"), f.integer("count"), f.texts("examples"))


@dataclass(frozen=True)
class InputFile:
    """One input file (or archive) as read: the manifest's provenance."""

    path: str  # its label
    size: int  # bytes
    sha256: str

    def to_json(self) -> dict:
        return {"path": self.path, "size": self.size, "sha256": self.sha256}

    @classmethod
    def from_json(cls, obj: object, what: str = "input") -> InputFile:
        f = _Fields(obj, what)
        return cls(f.text("path"), f.integer("size"), f.text("sha256"))


# --- staging ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class StagedProblem:
    """A problem staging met: ``entry`` (the entry kind, '' when it concerns no entry), ``subject``
    and ``seq`` say what it was staging, so that planning can charge it to that sequence."""

    source: str
    message: str
    reason: str
    entry: str = ""
    subject: str = ""
    seq: str = ""

    @property
    def rejected(self) -> Rejected:
        return Rejected(self.source, self.reason, self.message)

    def to_json(self) -> dict:
        return {"source": self.source, "message": self.message, "reason": self.reason, "entry": self.entry,
                "subject": self.subject, "seq": self.seq}

    @classmethod
    def from_json(cls, obj: object, what: str = "staged problem") -> StagedProblem:
        f = _Fields(obj, what)
        return cls(f.text("source"), f.text("message"), f.text("reason"), f.text("entry"), f.text("subject"),
                   f.text("seq"))


@dataclass(frozen=True)
class StagedScan:
    """One sequence's scan frames as staged: ``frames`` × ``vertices`` raw (T, V, 3) float32 in
    the ``.npy`` ``file`` (relative to the work folder for a staged copy; the absolute path of a
    frame stack read in place, container ``ROWS``, whose ``rows`` are the sequence's frames in
    order; ``rows`` is empty otherwise). ``split`` and ``fps`` are the corpus' ('' and 0 where it
    states none); ``first_frame``, the number of its first frame where its frames are numbered
    (fxh_data.corpora.numbering; None for a whole-sequence array)."""

    sequence: SequenceId
    source: str
    container: str  # one of CONTAINERS
    frames: int
    vertices: int
    file: str
    rows: tuple[int, ...] = ()
    split: str = ""
    fps: int = 0
    first_frame: int | None = None

    @property
    def staged_copy(self) -> bool:
        """Whether ``file`` is fxh's own copy in the work folder (removed once written)."""
        return self.container != ROWS

    def to_json(self) -> dict:
        return {**_sequence_json(self.sequence), "source": self.source, "container": self.container,
                "frames": self.frames, "vertices": self.vertices, "file": self.file, "rows": list(self.rows),
                "split": self.split, "fps": self.fps, "first_frame": self.first_frame}

    @classmethod
    def from_json(cls, obj: object, what: str = "staged scan") -> StagedScan:
        f = _Fields(obj, what)
        return cls(_sequence(f), f.text("source"), f.one_of("container", CONTAINERS), f.integer("frames"),
                   f.integer("vertices"), f.text("file"), f.integers("rows"), f.text("split"), f.integer("fps"),
                   f.integer("first_frame", optional=True))


@dataclass(frozen=True)
class StagedAudio:
    """One sequence's audio as staged: ``samples`` 16 kHz mono float32 in the (N,) ``.npy``
    ``file`` (relative to the work folder); ``split`` and ``fps`` as for ``StagedScan``."""

    sequence: SequenceId
    source: str
    samples: int
    file: str
    split: str = ""
    fps: int = 0

    def to_json(self) -> dict:
        return {**_sequence_json(self.sequence), "source": self.source, "samples": self.samples, "file": self.file,
                "split": self.split, "fps": self.fps}

    @classmethod
    def from_json(cls, obj: object, what: str = "staged audio") -> StagedAudio:
        f = _Fields(obj, what)
        return cls(_sequence(f), f.text("source"), f.integer("samples"), f.text("file"), f.text("split"),
                   f.integer("fps"))


@dataclass(frozen=True)
class StagedTemplate:
    """A template (or topology) mesh as staged: a ``.npz`` ``file`` (relative to the work folder)
    holding ``vertices`` (V, 3) float64 raw units and, where the mesh has any, ``faces`` (F, 3)
    int32. ``subject`` is '' for a topology mesh."""

    subject: str
    source: str
    vertices: int  # V
    faces: int  # F, 0 for none
    file: str

    def to_json(self) -> dict:
        return {"subject": self.subject, "source": self.source, "vertices": self.vertices, "faces": self.faces,
                "file": self.file}

    @classmethod
    def from_json(cls, obj: object, what: str = "staged template") -> StagedTemplate:
        f = _Fields(obj, what)
        return cls(f.text("subject"), f.text("source"), f.integer("vertices"), f.integer("faces"), f.text("file"))


@dataclass
class StagedTask:
    """What one staging task read and staged, and every problem it met: its marker (filled in as
    the task runs; a marker on disk means the task is finished)."""

    task: str  # fxh_data.prepare.stage.Task.id
    inputs: list[InputFile] = field(default_factory=list)
    scans: list[StagedScan] = field(default_factory=list)
    audio: list[StagedAudio] = field(default_factory=list)
    templates: list[StagedTemplate] = field(default_factory=list)
    topologies: list[StagedTemplate] = field(default_factory=list)
    problems: list[StagedProblem] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)  # the first few files it did not use
    ignored_count: int = 0  # all of them
    synthetic: bool = False  # it met the marker of a corpus made by ``fxh-data synth``

    def to_json(self) -> dict:
        return {"task": self.task, "inputs": [r.to_json() for r in self.inputs],
                "scans": [r.to_json() for r in self.scans], "audio": [r.to_json() for r in self.audio],
                "templates": [r.to_json() for r in self.templates],
                "topologies": [r.to_json() for r in self.topologies],
                "problems": [r.to_json() for r in self.problems], "ignored": list(self.ignored),
                "ignored_count": self.ignored_count, "synthetic": self.synthetic}

    @classmethod
    def from_json(cls, obj: object, what: str = "task marker") -> StagedTask:
        f = _Fields(obj, what)
        return cls(f.text("task"), f.records("inputs", InputFile.from_json), f.records("scans", StagedScan.from_json),
                   f.records("audio", StagedAudio.from_json), f.records("templates", StagedTemplate.from_json),
                   f.records("topologies", StagedTemplate.from_json), f.records("problems", StagedProblem.from_json),
                   list(f.texts("ignored")), f.integer("ignored_count"), f.flag("synthetic"))


# --- planning --------------------------------------------------------------------------------
def _alignment_json(al: Alignment) -> dict:
    return {"frames": al.frames, "scan_frames": al.scan_frames, "audio_samples": al.audio_samples,
            "mismatch_s": al.mismatch_s, "fps": al.fps}


def _alignment(obj: object, what: str) -> Alignment:
    f = _Fields(obj, what)
    return Alignment(f.integer("frames"), f.integer("scan_frames"), f.integer("audio_samples"), f.number("mismatch_s"),
                     f.integer("fps"))


@dataclass(frozen=True)
class PlannedSample:
    """A sequence planning decided to write: its scan and audio, their ``alignment``, the
    ``shard`` it goes in (its index) and its ``emotion`` (an index into the dataset's emotions)."""

    sequence: SequenceId
    alignment: Alignment
    scan: StagedScan
    audio: StagedAudio
    shard: int = 0
    emotion: int = 0

    @property
    def key(self) -> str:
        return self.sequence.key

    @property
    def split(self) -> str:
        """The split the corpus put it in ('' for none)."""
        return self.scan.split

    def to_json(self) -> dict:
        return {"sequence": _sequence_json(self.sequence), "alignment": _alignment_json(self.alignment),
                "scan": self.scan.to_json(), "audio": self.audio.to_json(), "shard": self.shard,
                "emotion": self.emotion}

    @classmethod
    def from_json(cls, obj: object, what: str = "planned sample") -> PlannedSample:
        f = _Fields(obj, what)
        return cls(f.record("sequence", lambda o, w: _sequence(_Fields(o, w))), f.record("alignment", _alignment),
                   f.record("scan", StagedScan.from_json), f.record("audio", StagedAudio.from_json), f.integer("shard"),
                   f.integer("emotion"))


# --- the manifest and the shards ---------------------------------------------------------------
@dataclass(frozen=True)
class Member:
    """Where one member of a sample lies in its shard: its data's byte ``offset`` and ``size``, its
    ``sha256``; for a ``.npy`` member also the byte offset of the array data after its header
    (``data_offset``: 64-byte aligned, for memory mapping), its ``dtype`` ('<f4'…) and ``shape``."""

    offset: int
    size: int
    sha256: str
    data_offset: int | None = None
    dtype: str | None = None
    shape: tuple[int, ...] | None = None

    def to_json(self) -> dict:
        out: dict = {"offset": self.offset, "size": self.size, "sha256": self.sha256}
        if self.data_offset is not None:
            out.update(data_offset=self.data_offset, dtype=self.dtype, shape=list(self.shape))
        return out

    @classmethod
    def from_json(cls, obj: object, what: str = "member") -> Member:
        f = _Fields(obj, what)
        data_offset = f.integer("data_offset", optional=True)
        if data_offset is None:
            return cls(f.integer("offset"), f.integer("size"), f.text("sha256"))
        return cls(f.integer("offset"), f.integer("size"), f.text("sha256"), data_offset, f.text("dtype"),
                   f.integers("shape"))


def _members(obj: object, what: str) -> dict[str, Member]:
    f = _Fields(obj, what)
    return {name: Member.from_json(mem, f"{what}.{name}") for name, mem in f.obj.items()}


@dataclass(frozen=True, kw_only=True)
class SampleInfo:
    """What a sample's manifest record and its metadata member share: its ``key``, ``subject``,
    ``sequence`` name, ``sentence`` id (None where the corpus gives none), ``emotion`` (an index
    into the manifest's emotions), ``intensity`` (None where not given), ``frames`` T, the
    ``audio_samples`` (16 kHz) aligned with them, ``audio_aligned`` ([start, stop) of those in the
    audio member; None in schema 1), ``scan_frames`` and ``audio_samples_original`` before
    cropping, and ``mismatch_s`` (seconds, audio minus scan duration)."""

    key: str
    subject: str
    sequence: str
    sentence: int | None
    emotion: int
    intensity: int | None = None
    frames: int
    audio_samples: int
    audio_aligned: tuple[int, int] | None = None
    scan_frames: int
    audio_samples_original: int
    mismatch_s: float

    def to_json(self) -> dict:
        out: dict = {"key": self.key, "subject": self.subject, "sequence": self.sequence, "sentence": self.sentence,
                     "emotion": self.emotion, "frames": self.frames, "audio_samples": self.audio_samples,
                     "scan_frames": self.scan_frames, "audio_samples_original": self.audio_samples_original,
                     "mismatch_s": self.mismatch_s}
        if self.intensity is not None:
            out["intensity"] = self.intensity
        if self.audio_aligned is not None:
            out["audio_aligned"] = list(self.audio_aligned)
        return out

    @staticmethod
    def _fields(f: _Fields) -> dict:
        if "sentence" not in f.obj:
            raise DatasetError(f"{f.what}: field 'sentence' is missing")
        return dict(key=f.text("key"), subject=f.text("subject"), sequence=f.text("sequence"),
                    sentence=f.integer("sentence", optional=True), emotion=f.integer("emotion"),
                    intensity=f.integer("intensity", optional=True), frames=f.integer("frames"),
                    audio_samples=f.integer("audio_samples"),
                    audio_aligned=f.integers("audio_aligned", 2, optional=True),
                    scan_frames=f.integer("scan_frames"), audio_samples_original=f.integer("audio_samples_original"),
                    mismatch_s=f.number("mismatch_s"))

    @classmethod
    def from_json(cls, obj: object, what: str = "sample") -> SampleInfo:
        return cls(**cls._fields(_Fields(obj, what)))

    def shared(self) -> dict:
        """The ``SampleInfo`` fields of this record, as keyword arguments (to build a record of
        another kind for the same sample)."""
        return {name: getattr(self, name) for name in SampleInfo.__dataclass_fields__}


@dataclass(frozen=True, kw_only=True)
class SampleRecord(SampleInfo):
    """A sample's record in the manifest: ``SampleInfo``, the ``shard`` (file name) holding it and
    its ``members`` (member name, fxh_data.dataset.shards: VERTICES…, → ``Member``); ``first_frame``, the
    number of its first scan frame where the corpus numbers its frames (0, 1, 102…: absent for a
    whole-sequence array and in datasets written before it was recorded)."""

    shard: str
    members: dict[str, Member]
    first_frame: int | None = None

    def to_json(self) -> dict:
        out = {**super().to_json(), "shard": self.shard,
               "members": {name: m.to_json() for name, m in self.members.items()}}
        if self.first_frame is not None:
            out["first_frame"] = self.first_frame
        return out

    @classmethod
    def from_json(cls, obj: object, what: str = "sample") -> SampleRecord:
        f = _Fields(obj, what)
        return cls(**cls._fields(f), shard=f.text("shard"), members=f.record("members", _members),
                   first_frame=f.integer("first_frame", optional=True))


@dataclass(frozen=True, kw_only=True)
class SampleMeta(SampleInfo):
    """A sample's metadata member (``<key>.json`` in its shard): ``SampleInfo`` and what a reader
    of the shard alone needs: ``fps``, ``sample_rate`` (16000), the normalisation ``recipe`` and
    the ``vertex_encoding`` ('float32' or 'float16')."""

    fps: int
    sample_rate: int
    recipe: str
    vertex_encoding: str

    def to_json(self) -> dict:
        return {**super().to_json(), "fps": self.fps, "sample_rate": self.sample_rate, "recipe": self.recipe,
                "vertex_encoding": self.vertex_encoding}

    @classmethod
    def from_json(cls, obj: object, what: str = "sample metadata") -> SampleMeta:
        f = _Fields(obj, what)
        return cls(**cls._fields(f), fps=f.integer("fps"), sample_rate=f.integer("sample_rate"),
                   recipe=f.text("recipe"), vertex_encoding=f.text("vertex_encoding"))


@dataclass(frozen=True)
class ShardEntry:
    """A shard in the manifest: its file ``name``, ``sha256``, ``size`` (bytes) and the number of
    ``samples`` it holds."""

    name: str
    sha256: str
    size: int
    samples: int

    def to_json(self) -> dict:
        return {"name": self.name, "sha256": self.sha256, "size": self.size, "samples": self.samples}

    @classmethod
    def from_json(cls, obj: object, what: str = "shard") -> ShardEntry:
        f = _Fields(obj, what)
        return cls(f.text("name"), f.text("sha256"), f.integer("size"), f.integer("samples"))


@dataclass(frozen=True)
class WrittenShard:
    """A shard once written (its resume record): its file ``name``, ``sha256`` and ``size``
    (bytes), its ``samples`` in order, the ``plan`` (hash) it was written for, the largest
    float16 round-trip error of its vertices (normalised units; None for float32 vertices), and
    the planned samples it did not write because their content breaks validate's bounds
    (``skipped``)."""

    name: str
    sha256: str
    size: int
    samples: tuple[SampleRecord, ...]
    plan: str
    float16_max_error: float | None = None
    skipped: tuple[Skipped, ...] = ()

    @property
    def entry(self) -> ShardEntry:
        """Its entry in the manifest."""
        return ShardEntry(self.name, self.sha256, self.size, len(self.samples))

    def to_json(self) -> dict:
        return {"name": self.name, "sha256": self.sha256, "size": self.size,
                "samples": [s.to_json() for s in self.samples], "plan": self.plan,
                "float16_max_error": self.float16_max_error, "skipped": [k.to_json() for k in self.skipped]}

    @classmethod
    def from_json(cls, obj: object, what: str = "shard record") -> WrittenShard:
        f = _Fields(obj, what)
        return cls(f.text("name"), f.text("sha256"), f.integer("size"),
                   tuple(f.records("samples", SampleRecord.from_json)), f.text("plan"),
                   f.number("float16_max_error", optional=True), tuple(f.records("skipped", Skipped.from_json)))


@dataclass(frozen=True)
class VertexSubsetRecord:
    """The manifest's ``vertex_subset`` (``prepare --vertices``): the index ``file`` as given,
    its ``sha256``, its ``form`` (indices or mask), the template mesh's vertex and face counts
    and how many of each were kept (faces: those with all three vertices kept), in mesh order."""

    file: str
    sha256: str
    form: str
    mesh_vertices: int
    kept: int
    mesh_faces: int
    kept_faces: int

    def to_json(self) -> dict:
        return {"file": self.file, "sha256": self.sha256, "form": self.form, "mesh_vertices": self.mesh_vertices,
                "kept": self.kept, "mesh_faces": self.mesh_faces, "kept_faces": self.kept_faces, "order": "mesh"}

    @classmethod
    def from_json(cls, obj: object, what: str = "vertex_subset") -> VertexSubsetRecord:
        f = _Fields(obj, what)
        return cls(f.text("file"), f.text("sha256"), f.one_of("form", ("indices", "mask")), f.integer("mesh_vertices"),
                   f.integer("kept"), f.integer("mesh_faces"), f.integer("kept_faces"))


@dataclass(frozen=True)
class RegionList:
    """One region list of the manifest's ``regions``: its ``file`` as given, ``sha256``, how many
    ``vertices`` it holds and the ``array`` of templates.npz holding them (into the dataset's vertices)."""

    file: str
    sha256: str
    vertices: int
    array: str

    def to_json(self) -> dict:
        return {"file": self.file, "sha256": self.sha256, "vertices": self.vertices, "array": self.array}

    @classmethod
    def from_json(cls, obj: object, what: str) -> RegionList:
        f = _Fields(obj, what)
        return cls(f.text("file"), f.text("sha256"), f.integer("vertices"), f.text("array"))


@dataclass(frozen=True)
class RegionsRecord:
    """The manifest's ``regions`` (``prepare --regions``): the ``folder`` the lists came from, what
    they indexed (``indexing``: full or subset) and the lip (``lve``) and upper-face (``fdd``) lists."""

    folder: str
    indexing: str
    lve: RegionList
    fdd: RegionList

    def to_json(self) -> dict:
        return {"folder": self.folder, "indexing": self.indexing, "lve": self.lve.to_json(), "fdd": self.fdd.to_json()}

    @classmethod
    def from_json(cls, obj: object, what: str = "regions") -> RegionsRecord:
        f = _Fields(obj, what)
        return cls(f.text("folder"), f.one_of("indexing", ("full", "subset")), f.record("lve", RegionList.from_json),
                   f.record("fdd", RegionList.from_json))
