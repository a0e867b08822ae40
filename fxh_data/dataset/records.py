"""The typed records that pass between the stages of ``prepare`` and into the manifest.

Staging (``fxh_data.prepare.stage``) writes one ``StagedTask`` marker per task; planning
(``fxh_data.prepare.plan``) turns its staged scans, audio and templates into ``PlannedSample`` values
and ``Skipped`` / ``Rejected`` report entries; writing a shard yields a ``WrittenShard`` with one
``SampleRecord`` (the manifest's record of a sample) per sample, and a ``SampleMeta`` is the
sample's ``<key>.json`` shard member. ``validate`` reads the manifest back into the same records.

Each is a ``fxh_data.dataset.codec.Record``: its JSON is its dataclass fields, read back
trusting nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fxh_data.corpora import BIWI_EMOTIONS, SequenceId
from fxh_data.dataset.codec import ABSENT, CHOICES, FLAT, LOCAL, OMITTED, Absent, Record
from fxh_data.errors import DatasetError
from fxh_data.motion.representation import Representation
from fxh_data.prepare.align import Alignment

# How a staged scan's frames are stored, in the order planning prefers one of two copies of the
# same sequence (a lossless archive of frames first, rows of a stack read in place last).
CONTAINERS = ("tar", "tgz", "frames", "array", "rows", "motion")
ROWS = "rows"  # rows of a frame stack, read in place by stage 2: there is no staged copy to remove
MOTION_CONTAINER = "motion"  # a (T, C) float32 motion of weights or parameters (Sink.stage_motion)


# --- the report ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rejected(Record, what="rejected entry"):
    """An input (file, archive member, listing row) that was not used: the manifest's
    ``rejected`` entries, and the problems planning weighs before it skips a sequence."""

    source: str  # the input, as labels name it (fxh_data.prepare.stage.source_labels)
    reason: str  # a short code of the manifest schema's ``reasoned.reason``
    message: str


@dataclass(frozen=True)
class Skipped(Record, what="skipped entry"):
    """A sequence of the corpus that was not written, and why: the manifest's ``skipped`` entries."""

    key: str
    subject: str
    sequence: str
    reason: str
    message: str
    source: str  # the input that explains it


@dataclass(frozen=True)
class Ignored(Record, what="ignored entry"):
    """Files of one source that the corpus does not use: how many, and the first few names."""

    source: str
    count: int
    examples: tuple[str, ...]


@dataclass(frozen=True)
class InputFile(Record, what="input"):
    """One input file (or archive) as read: the manifest's provenance."""

    path: str  # its label
    size: int  # bytes
    sha256: str


# --- staging ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class StagedProblem(Record, what="staged problem"):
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


@dataclass(frozen=True)
class StagedScan(Record, what="staged scan"):
    """One sequence's scan frames as staged: ``frames`` × ``vertices`` raw (T, V, 3) float32 in
    the ``.npy`` ``file`` (relative to the work folder for a staged copy; the absolute path of a
    frame stack read in place, container ``ROWS``, whose ``rows`` are the sequence's frames in
    order; ``rows`` is empty otherwise). ``split`` and ``fps`` are the corpus' ('' and 0 where it
    states none); ``first_frame``, the number of its first frame where its frames are numbered
    (fxh_data.corpora.numbering; None for a whole-sequence array). A motion of weights or
    parameters (container ``MOTION_CONTAINER``) has no vertices (``vertices`` 0): ``file`` holds
    (T, C) float32 in the order of its ``representation``'s channels, and ``source_order`` is the
    source's column (0-based) of each of them where the source's order was another (None: the same)."""

    sequence: SequenceId = field(metadata={FLAT: True})
    source: str
    container: str = field(metadata={CHOICES: CONTAINERS})
    frames: int
    vertices: int
    file: str
    rows: tuple[int, ...] = ()
    split: str = ""
    fps: int = 0
    first_frame: int | None = None
    representation: Representation | None = field(default=None, metadata={OMITTED: True})
    source_order: tuple[int, ...] | None = field(default=None, metadata={OMITTED: True})

    @property
    def motion(self) -> bool:
        """Whether it is a motion of weights or parameters (not vertices)."""
        return self.representation is not None

    @property
    def staged_copy(self) -> bool:
        """Whether ``file`` is fxh's own copy in the work folder (removed once written)."""
        return self.container != ROWS


@dataclass(frozen=True)
class StagedAudio(Record, what="staged audio"):
    """One sequence's audio as staged: ``samples`` 16 kHz mono float32 in the (N,) ``.npy``
    ``file`` (relative to the work folder); ``split`` and ``fps`` as for ``StagedScan``."""

    sequence: SequenceId = field(metadata={FLAT: True})
    source: str
    samples: int
    file: str
    split: str = ""
    fps: int = 0


@dataclass(frozen=True)
class StagedTemplate(Record, what="staged template"):
    """A template (or topology) mesh as staged: a ``.npz`` ``file`` (relative to the work folder)
    holding ``vertices`` (V, 3) float64 raw units and, where the mesh has any, ``faces`` (F, 3)
    int32. ``subject`` is '' for a topology mesh."""

    subject: str
    source: str
    vertices: int  # V
    faces: int  # F, 0 for none
    file: str


@dataclass
class StagedTask(Record, what="task marker"):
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


# --- planning --------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlannedSample(Record, what="planned sample"):
    """A sequence planning decided to write: its scan and audio, their ``alignment``, the
    ``shard`` it goes in (its index) and its ``emotion`` (an index into the dataset's emotions);
    for a motion whose declared channel order is not the dataset's (a custom set given in another
    order), ``columns``: the staged motion's column of each of the dataset's channels."""

    sequence: SequenceId
    alignment: Alignment
    scan: StagedScan
    audio: StagedAudio
    shard: int = 0
    emotion: int = 0
    columns: tuple[int, ...] | None = field(default=None, metadata={OMITTED: True})

    @property
    def source_order(self) -> tuple[int, ...] | None:
        """The source's column of each of the dataset's channels, where the source's order is not
        the dataset's (None: the same, or no motion)."""
        staged = self.scan.source_order
        if self.columns is None:
            return staged
        order = tuple(self.columns) if staged is None else tuple(staged[c] for c in self.columns)
        return None if order == tuple(range(len(order))) else order

    @property
    def key(self) -> str:
        return self.sequence.key

    @property
    def split(self) -> str:
        """The split the corpus put it in ('' for none)."""
        return self.scan.split


# --- the manifest and the shards ---------------------------------------------------------------
@dataclass(frozen=True)
class Member(Record, what="member"):
    """Where one member of a sample lies in its shard: its data's byte ``offset`` and ``size``, its
    ``sha256``; for a ``.npy`` member also the byte offset of the array data after its header
    (``data_offset``: 64-byte aligned, for memory mapping), its ``dtype`` ('<f4'…) and ``shape``."""

    offset: int
    size: int
    sha256: str
    data_offset: int | None = field(default=None, metadata={OMITTED: True})
    dtype: str | None = field(default=None, metadata={OMITTED: True})
    shape: tuple[int, ...] | None = field(default=None, metadata={OMITTED: True})

    def check(self, what: str) -> None:
        if self.data_offset is not None:  # an array member says what its data is
            for name in ("dtype", "shape"):
                if getattr(self, name) is None:
                    raise DatasetError(f"{what}: field {name!r} is missing")


@dataclass(frozen=True, kw_only=True)
class SampleInfo(Record, what="sample"):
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
    intensity: int | None = field(default=None, metadata={OMITTED: True})
    frames: int
    audio_samples: int
    audio_aligned: tuple[int, int] | None = field(default=None, metadata={OMITTED: True})
    scan_frames: int
    audio_samples_original: int
    mismatch_s: float

    def shared(self) -> dict:
        """The ``SampleInfo`` fields of this record, as keyword arguments (to build a record of
        another kind for the same sample)."""
        return {name: getattr(self, name) for name in SampleInfo.__dataclass_fields__}


@dataclass(frozen=True, kw_only=True)
class SampleRecord(SampleInfo, what="sample"):
    """A sample's record in the manifest: ``SampleInfo``, the ``shard`` (file name) holding it and
    its ``members`` (member name, fxh_data.dataset.shards: VERTICES…, → ``Member``); ``first_frame``, the
    number of its first scan frame where the corpus numbers its frames (0, 1, 102…: absent for a
    whole-sequence array and in datasets written before it was recorded); ``source_order``, for a
    motion of weights or parameters whose source file had its channels in another order: the
    source's column (0-based) of each of the dataset's channels (absent where it was the same)."""

    shard: str
    members: dict[str, Member]
    first_frame: int | None = field(default=None, metadata={OMITTED: True})
    source_order: tuple[int, ...] | None = field(default=None, metadata={OMITTED: True})

    def check(self, what: str) -> None:
        if self.source_order is not None and sorted(self.source_order) != list(range(len(self.source_order))):
            raise DatasetError(f"{what}: field 'source_order' is no order of columns 0–{len(self.source_order) - 1}")


@dataclass(frozen=True, kw_only=True)
class SampleMeta(SampleInfo, what="sample metadata"):
    """A sample's metadata member (``<key>.json`` in its shard): ``SampleInfo`` and what a reader
    of the shard alone needs: ``fps``, ``sample_rate`` (16000), the normalisation ``recipe``, the
    ``vertex_encoding`` ('float32' or 'float16') and, for a motion of weights or parameters, its
    ``representation`` (the channel names in the order of the ``motion.npy`` columns; absent for
    vertices)."""

    fps: int
    sample_rate: int
    recipe: str
    vertex_encoding: str
    representation: Representation | None = field(default=None, metadata={OMITTED: True})


@dataclass(frozen=True)
class ShardEntry(Record, what="shard"):
    """A shard in the manifest: its file ``name``, ``sha256``, ``size`` (bytes) and the number of
    ``samples`` it holds."""

    name: str
    sha256: str
    size: int
    samples: int


@dataclass(frozen=True)
class WrittenShard(Record, what="shard record"):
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


@dataclass(frozen=True)
class VertexSubsetRecord(Record, what="vertex_subset"):
    """The manifest's ``vertex_subset`` (``prepare --vertices``): the index ``file`` as given,
    its ``sha256``, its ``form`` (indices or mask), the template mesh's vertex and face counts
    and how many of each were kept (faces: those with all three vertices kept), in mesh order."""

    file: str
    sha256: str
    form: str = field(metadata={CHOICES: ("indices", "mask")})
    mesh_vertices: int
    kept: int
    mesh_faces: int
    kept_faces: int
    order: str = field(default="mesh", metadata={CHOICES: ("mesh",)})


@dataclass(frozen=True)
class RegionList(Record, what="region list"):
    """One region list of the manifest's ``regions``: its ``file`` as given, ``sha256``, how many
    ``vertices`` it holds and the ``array`` of templates.npz holding them (into the dataset's vertices)."""

    file: str
    sha256: str
    vertices: int
    array: str


@dataclass(frozen=True)
class RegionsRecord(Record, what="regions"):
    """The manifest's ``regions`` (``prepare --regions``): the ``folder`` the lists came from, what
    they indexed (``indexing``: full or subset) and the lip (``lve``) and upper-face (``fdd``) lists."""

    folder: str
    indexing: str = field(metadata={CHOICES: ("full", "subset")})
    lve: RegionList
    fdd: RegionList


@dataclass(frozen=True)
class TemplatesEntry(Record, what="templates"):
    """The manifest's ``templates``: the templates file's name, ``size`` (bytes) and ``sha256``."""

    file: str
    size: int
    sha256: str


@dataclass(frozen=True)
class SubjectEntry(Record, what="subject"):
    """A subject of the manifest's ``subjects``: where its template came from, its ``vertices``,
    how many ``samples`` it has and its raw units and axes (``space``: the schema's space object,
    None where not declared, ABSENT in datasets written before it was recorded)."""

    template_source: str
    vertices: int
    samples: int
    space: dict | None | Absent = ABSENT


@dataclass(frozen=True)
class Normalisation(Record, what="normalisation"):
    """The manifest's ``normalisation``: the ``recipe`` and each subject's statistics as JSON
    (``fxh_data.prepare.normalize.SubjectStats.from_json`` reads one)."""

    recipe: str
    subjects: dict[str, dict]


@dataclass(frozen=True)
class Counts(Record, what="counts"):
    """The manifest's ``counts``: sequences of the input, written, skipped."""

    input_sequences: int
    written: int
    skipped: int


@dataclass(frozen=True)
class Provenance(Record, what="provenance"):
    """The manifest's ``provenance``: every input file as read, and each written sequence's
    inputs (key → {scan, audio, template}: labels)."""

    inputs: tuple[InputFile, ...]
    sequences: dict[str, dict]


DERIVATIONS = ("decode", "fit")  # how a derived dataset's motion was made from its source's


@dataclass(frozen=True, kw_only=True)
class Derivation(Record, what="derivation"):
    """The manifest's ``derivation``: how a dataset was made from another prepared dataset
    (``fxh_data.prepare.derive``): the ``operation`` ('decode': weights or parameters to
    vertices; 'fit': vertices to weights or parameters), the source dataset's
    ``source_manifest_sha256``, the rig or model ``file`` used (as given) and its ``sha256``, the
    ``options`` of the operation (JSON), and for a fit its ``residual``: per sample key, each
    frame's residual (metres, RMS over the vertices); None for a decode."""

    operation: str = field(metadata={CHOICES: DERIVATIONS})
    source_manifest_sha256: str
    file: str
    sha256: str
    options: dict
    residual: dict[str, tuple[float, ...]] | None = field(default=None, metadata={OMITTED: True})


@dataclass(frozen=True, kw_only=True)
class Manifest(Record, what="manifest"):
    """A dataset's ``manifest.json`` (``schemas/manifest.schema.json`` says what each field
    means): its samples' records in order, its shards, splits (preset → split → keys), the
    normalisation, the identity vocabulary (``emotions``, ``intensities``: schema 3 only, else
    None; ``emotion_labels`` / ``emotion_intensities`` answer for every schema). ``tool``,
    ``alignment`` and ``space`` are kept as their JSON objects; ``folder`` and ``file_id`` are no
    JSON: where ``load_manifest`` read it."""

    format: str
    schema_version: int
    tool: dict
    corpus: str
    synthetic: bool
    fps: int
    source_fps: int
    sample_rate: int
    samples_per_frame: float
    vertices: int
    vertex_encoding: str
    float16_max_error: float | None
    space: dict | None | Absent = ABSENT
    normalisation: Normalisation
    alignment: dict
    templates: TemplatesEntry
    subjects: dict[str, SubjectEntry]
    samples: tuple[SampleRecord, ...]
    shards: tuple[ShardEntry, ...]
    emotions: tuple[str, ...] | None = field(default=None, metadata={OMITTED: True})
    intensities: tuple[int, ...] | None = field(default=None, metadata={OMITTED: True})
    splits: dict[str, dict[str, list[str]]]
    default_split: str | None
    counts: Counts
    skipped: tuple[Skipped, ...]
    rejected: tuple[Rejected, ...]
    ignored: tuple[Ignored, ...]
    provenance: Provenance
    vertex_subset: VertexSubsetRecord | None = field(default=None, metadata={OMITTED: True})
    regions: RegionsRecord | None = field(default=None, metadata={OMITTED: True})
    # what the motion is (schema 4; None before: vertices of ``vertices``, see ``motion``)
    representation: Representation | None = field(default=None, metadata={OMITTED: True})
    # how it was derived from another dataset (fxh-data decode / fit), None for a prepared corpus
    derivation: Derivation | None = field(default=None, metadata={OMITTED: True})
    manifest_sha256: str
    # where it was read from (fxh_data.dataset.manifest.load_manifest): the folder, and the identity of the
    # file read (manifest.FileId) that a reader checks its build against; None for a manifest made otherwise
    folder: str | None = field(default=None, compare=False, metadata={LOCAL: True})
    file_id: tuple[int, int, int, int] | None = field(default=None, compare=False, metadata={LOCAL: True})

    @property
    def motion(self) -> Representation:
        """The dataset's motion representation; a dataset written before schema 4 has vertices."""
        return self.representation or Representation.vertices_of(self.vertices)

    @property
    def emotion_labels(self) -> tuple[str, ...]:
        """The emotion vocabulary: a sample's ``emotion`` indexes it. Datasets of schema 1 and 2
        (BIWI-shaped identity) have FaceXHuBERT's two labels."""
        return BIWI_EMOTIONS if self.emotions is None else self.emotions

    @property
    def emotion_intensities(self) -> tuple[int, ...]:
        """The emotion intensities the samples carry, sorted (none before schema 3)."""
        return () if self.intensities is None else self.intensities
