"""``prepare``: corpus (archives and/or folders) → normalised, audio-aligned, checksummed shards.

Stage 1 (``fxh_data.prepare.stage``) decodes every input once into ``DIR/.fxh-work``. Stage 2 decides,
deterministically, which sequences are written and which are skipped (and why), packs the
written ones in sorted order into shards, and writes each shard (normalising and cropping on
the way) under a temporary name before renaming it. The manifest is written last. Both stages
leave markers, so an interrupted run resumes where it stopped; the output depends only on the
decoded content, never on the order of the inputs, on archive vs folder, or on ``--jobs``.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import TypeVar

import numpy as np

from fxh_data import __version__
from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    AXIS_RULE,
    FRAME,
    PI_ABOUT_X,
    SEQUENCE,
    TARGET_FRONT,
    TARGET_UP,
    TEMPLATE,
    UNIT_METRES,
    CorpusSpace,
    SequenceId,
    corpora,
    get_corpus,
    natural_key,
    parse_axis,
)
from fxh_data.dataset.manifest import CHECKSUM_FIELD, MANIFEST, manifest_checksum, read_json, seal
from fxh_data.dataset.records import (
    CONTAINERS,
    Ignored,
    Member,
    PlannedSample,
    RegionList,
    RegionsRecord,
    Rejected,
    SampleInfo,
    SampleMeta,
    SampleRecord,
    Skipped,
    StagedAudio,
    StagedScan,
    StagedTask,
    StagedTemplate,
    VertexSubsetRecord,
    WrittenShard,
)
from fxh_data.dataset.shards import AUDIO as AUDIO_MEMBER
from fxh_data.dataset.shards import (
    FRAMESTATS,
    META,
    SHARD_NAME,
    SHARD_PATTERN,
    VERTEX_ENCODINGS,
    ShardWriter,
    member_size,
    tar_bytes,
    vertex_member,
)
from fxh_data.dataset.validate import sample_faults, template_fault
from fxh_data.errors import DatasetError, InputError, UsageError
from fxh_data.faults import crash_point
from fxh_data.io.atomic import npz_bytes, write_bytes, write_json
from fxh_data.io.outdir import OutputFolder, inside
from fxh_data.prepare.align import CAPTURE_RATES, SAMPLE_RATE, align, rate_hint
from fxh_data.prepare.normalize import RECIPES, SubjectStats, frame_stats, normalise, subject_stats
from fxh_data.prepare.splits import GIVEN_SPLIT, default_preset, splits_for
from fxh_data.prepare.stage import TaskPlan, marker_path, plan_tasks, run_task
from fxh_data.prepare.subset import FULL, REGION_ARRAY, REGION_INDEXING, VertexSelection, read_selection, subset_faces
from fxh_data.progress import MAX_JOBS, Progress, run_jobs

WORK = ".fxh-work"
TEMPLATES = "templates.npz"
FORMAT = "fxh-dataset"
# 3: free sequence names, optional sentence and intensity, the emotion an index into ``emotions``;
# 2: audio.npy holds the whole recording, the aligned span recorded
SCHEMA_VERSION = 3
_CHUNK_FRAMES = 16
R = TypeVar("R")
S = TypeVar("S", StagedScan, StagedAudio)
# The bounds of the options (fxh-data prepare's too): a bound keeps an absurd value from becoming
# an overflow, a giant allocation or a hang.
MAX_FPS = 1000  # frame rates above this are no scan's
MAX_TOLERANCE_S = 3600.0  # seconds of audio/scan mismatch
MAX_SHARD_BYTES = 10**12


@dataclass
class PrepareOptions:
    """What ``prepare`` makes of a corpus. Checked when made (``__post_init__``), with the rules
    and words of ``fxh-data prepare``'s options: ValueError, one line, for a value out of range,
    of the wrong type or not one of the choices."""

    corpus: str = "biwi"  # a name of ``fxh_data.corpora.corpora()``
    fps: int | None = None  # output frame rate, 1 to MAX_FPS; default: the corpus' (BIWI 25, VOCASET 30)
    source_fps: int | None = None  # the rate the scans are stored at, 1 to MAX_FPS; default: the corpus'
    recipe: str = "faceXhubert"  # one of fxh_data.prepare.normalize.RECIPES
    vertex_dtype: str = "float32"  # or 'float16' (offsets from the normalised template)
    tolerance_s: float = 0.2  # seconds, 0 to MAX_TOLERANCE_S
    allow_misaligned: bool = False
    shard_bytes: int = 512 * 10**6  # largest shard, 1 to MAX_SHARD_BYTES bytes
    jobs: int = 1  # worker processes, 1 to MAX_JOBS
    force: bool = False
    progress: bool = True
    # The corpus' space, where its files do not say it (a table's units/up/front cells override):
    # units (one of fxh_data.corpora.UNIT_METRES), up and front raw axes ('+y', '-z'…); None: the corpus'.
    units: str | None = None
    up: str | None = None
    front: str | None = None
    vertices: str | None = None  # an index file (fxh_data.prepare.subset): the vertices kept of every mesh; None: all
    regions: str | None = None  # a folder of lve.txt and fdd.txt (lip, upper-face vertices) recorded; None: none
    regions_indexing: str = FULL  # what the region lists index: 'full' (the whole mesh) or 'subset'

    def __post_init__(self) -> None:
        self.corpus = _choice("corpus", self.corpus, "corpus", list(corpora()))
        for name in ("fps", "source_fps"):
            if getattr(self, name) is not None:
                setattr(self, name, _integer(name, getattr(self, name), 1, MAX_FPS))
        self.recipe = _choice("recipe", self.recipe, "recipe", RECIPES)
        self.vertex_dtype = _choice("vertex_dtype", self.vertex_dtype, "vertex encoding", VERTEX_ENCODINGS)
        self.tolerance_s = _number("tolerance_s", self.tolerance_s, 0, MAX_TOLERANCE_S)
        self.shard_bytes = _integer("shard_bytes", self.shard_bytes, 1, MAX_SHARD_BYTES)
        self.jobs = _integer("jobs", self.jobs, 1, MAX_JOBS)
        for name in ("allow_misaligned", "force", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise UsageError(f"PrepareOptions.{name}: {getattr(self, name)!r} must be True or False")
        if self.units is not None:
            self.units = _choice("units", self.units, "unit", list(UNIT_METRES))
        for name in ("up", "front"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or parse_axis(value) is None):
                raise UsageError(f"PrepareOptions.{name}: {value!r} is not {AXIS_RULE}")
            setattr(self, name, None if value is None else parse_axis(value))
        try:
            self.space_for({})
        except ValueError as exc:
            raise UsageError(f"PrepareOptions: {exc}") from None
        for name in ("vertices", "regions"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, (str, os.PathLike)):
                raise UsageError(f"PrepareOptions.{name}: {value!r} must be a path (str or os.PathLike) or None")
            setattr(self, name, None if value is None else os.fspath(value))
        self.regions_indexing = _choice("regions_indexing", self.regions_indexing, "region indexing", REGION_INDEXING)

    def space_for(self, declared: dict[str, str]) -> CorpusSpace | None:
        """The space of a subject whose files declare ``declared`` ({"units"/"up"/"front": cell}):
        each part from its cell, else these options, else the corpus' ``space``; unitless where
        axes but no units are given, y up and front +z where units but no axes are; None where
        nothing is declared anywhere. ValueError (one line) for a bad or inconsistent declaration."""
        known = get_corpus(self.corpus).space
        given = {"units": self.units, "up": self.up, "front": self.front,
                 **{k: v for k, v in declared.items() if v}}
        if known is None and not any(given.values()):
            return None
        base = known or CorpusSpace.declared("unitless", TARGET_UP, TARGET_FRONT)
        if known is None and given["units"] is None:
            given["units"] = "unitless" if given["up"] or given["front"] else None
        return CorpusSpace.declared(given["units"] or base.unit, given["up"] or base.up, given["front"] or base.front)

    @property
    def frame_step(self) -> int:
        """Every frame_step-th scan frame is kept (after ``resolve_rates``)."""
        return self.source_fps // self.fps


def _integer(name: str, value: object, lo: int, hi: int) -> int:
    """``value`` as an int, where it is an integer (not a bool) from ``lo`` to ``hi``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise UsageError(f"PrepareOptions.{name}: {value!r} must be an integer from {lo} to {hi}")
    return int(value)


def _number(name: str, value: object, lo: float, hi: float) -> float:
    """``value`` as a float, where it is a finite number (not a bool) from ``lo`` to ``hi``."""
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
            or not math.isfinite(value) or not lo <= value <= hi):
        raise UsageError(f"PrepareOptions.{name}: {value!r} must be a number from {lo:g} to {hi:g}")
    return float(value)


def _choice(name: str, value: object, what: str, choices: list[str] | tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise UsageError(f"PrepareOptions.{name}: unknown {what} {value!r}; choose one of {', '.join(choices)}")
    return value


def source_paths(sources: object) -> list[str]:
    """``prepare``'s sources as a list of paths: one path (str or os.PathLike) is one source, else
    an iterable of them; ValueError (one line) for anything else or for none."""
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    if isinstance(sources, bytes) or not hasattr(sources, "__iter__"):
        raise UsageError(f"sources: {type(sources).__name__} is not a path (str or os.PathLike) or a list of paths")
    paths = []
    for s in sources:
        path = os.fspath(s) if isinstance(s, os.PathLike) else s
        if not isinstance(path, str):
            raise UsageError(f"sources: {s!r} is not a path (str or os.PathLike)")
        paths.append(path)
    if not paths:
        raise UsageError("sources: none given; name the corpus' archives and/or folders")
    return paths


@dataclass
class Plan:
    samples: list[PlannedSample] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    rejected: list[Rejected] = field(default_factory=list)
    templates: dict[str, StagedTemplate] = field(default_factory=dict)  # by subject
    topologies: list[StagedTemplate] = field(default_factory=list)  # meshes lending faces to templates without
    stats: dict[str, SubjectStats] = field(default_factory=dict)
    spaces: dict[str, CorpusSpace | None] = field(default_factory=dict)  # by subject: its declared space
    n_sequences: int = 0
    emotions: list[str] = field(default_factory=list)  # the emotion vocabulary: the conditioning one-hot's order
    selection: VertexSelection = field(default_factory=VertexSelection)  # --vertices and --regions
    keep: np.ndarray | None = None  # the sorted vertex indices kept of every mesh (None: all)
    regions: dict[str, np.ndarray] | None = None  # region name → indices into the kept vertices
    mesh_faces: tuple[int, int] = (0, 0)  # faces of the first template's mesh: all of them, and those kept


# --------------------------------------------------------------------------------------------
def resolve_rates(opts: PrepareOptions, sources: list[str] = ()) -> PrepareOptions:
    """Fill in the corpus' frame rates (the one ``sources`` state, else the corpus'); DatasetError
    unless the source rate is an integer multiple of the output rate (every k-th frame is kept,
    starting with the first)."""
    corpus = get_corpus(opts.corpus)
    source = opts.source_fps or corpus.source_rate(list(sources)) or corpus.source_fps
    fps = opts.fps or (corpus.default_fps if source == corpus.source_fps else source)
    if fps <= 0 or source <= 0 or source % fps:
        raise DatasetError(f"--fps {fps} does not divide the source rate {source} fps: fxh keeps every k-th "
                           "frame and does not interpolate scans")
    return replace(opts, fps=fps, source_fps=source)


@dataclass
class PrepareResult:
    """What ``prepare`` did: the dataset's manifest, and whether it was already up to date (the
    same command had finished before: nothing was read or rewritten). A manifest without samples
    is the report of a run that could write nothing: it is not kept on disk."""

    manifest: dict
    up_to_date: bool = False


def prepare(sources: list[str] | str | os.PathLike, out: str | os.PathLike, opts: PrepareOptions) -> PrepareResult:
    """Prepare the corpus in ``sources`` (archives and/or folders, in any order and mix) into the
    dataset folder ``out``: ``manifest.json``, ``templates.npz`` and ``shard-NNNNNN.tar`` (README,
    "The dataset format"). ``opts``: the corpus layout (``corpus``: 'biwi', 'vocaset',
    'faceformer', 'meshseq'), the normalisation ``recipe``, frame rates, float16 offsets, the
    audio/scan ``tolerance_s`` (seconds), ``shard_bytes``, ``jobs`` (worker processes),
    ``progress`` (bars on stderr).

    Returns a ``PrepareResult``: ``manifest`` (the dict written to ``out/manifest.json``; its
    ``counts``, ``skipped``, ``rejected`` and ``ignored`` say what happened to every input) and
    ``up_to_date``. Bad input never raises: each problem is an entry of the manifest. Raises
    ``InputError`` for a source that does not exist or is no archive or folder, ``DatasetError``
    for an ``out`` that cannot be used (one line each).

    ``out`` must be new, empty or an fxh dataset folder; it is locked while the run writes.
    Every source is checked before anything is written or removed. The same command on a
    finished dataset is up to date; a different one is refused (naming what differs) unless
    ``opts.force``. A run that writes no sample keeps nothing in ``out`` and returns its report.
    ``sources`` may be one path; a source, ``out`` or ``opts`` of the wrong kind is a ValueError."""
    sources = source_paths(sources)
    if not isinstance(out, (str, os.PathLike)):
        raise UsageError(f"out: {type(out).__name__} is not a path (str or os.PathLike)")
    out = os.fspath(out)
    if not isinstance(opts, PrepareOptions):
        raise UsageError(f"opts: {type(opts).__name__} is not a PrepareOptions")
    opts = resolve_rates(opts, sources)
    corpus = get_corpus(opts.corpus)
    _check_disjoint(sources, out)
    selection = read_selection(opts.vertices, opts.regions, opts.regions_indexing)
    task_plan = plan_tasks(sources, corpus)
    declared = corpus.declared_spaces(sources)
    request = _request(sources, opts, task_plan)
    if selection.digest():  # only where given: the request of a dataset made without them is unchanged
        request["selection"] = selection.digest()
    with OutputFolder(out, "dataset", legacy=_is_legacy_dataset) as folder:
        try:
            done = _reconcile(folder, request, opts.force)
        except BaseException:
            folder.remove_if_created()
            raise
        if done is not None:
            return PrepareResult(done, up_to_date=True)
        folder.write_marker(request)
        folder.clear_partials(_is_own_name)
        manifest = _build(task_plan, opts, out, declared, selection)
        if not manifest["samples"]:  # a failed run: its report is returned, no empty dataset stays behind
            _clear_dataset(out)
            os.remove(folder.marker)
            folder.remove_if_created()
    return PrepareResult(manifest)


def _build(task_plan: TaskPlan, opts: PrepareOptions, out: str, declared: dict[str, dict[str, str]],
           selection: VertexSelection | None = None) -> dict:
    work = os.path.join(out, WORK)
    for sub in ("tasks", "raw", "audio", "templates", "shards"):
        os.makedirs(os.path.join(work, sub), exist_ok=True)
    markers = _run_stage1(task_plan, opts, work)
    plan = _plan(task_plan, markers, opts, work, declared, selection or VertexSelection())
    _assign_shards(plan, opts)
    templates_npz = _templates_npz(plan, work, opts)
    shard_records = _run_stage2(plan, opts, work, out, templates_npz)
    write_bytes(os.path.join(out, TEMPLATES), templates_npz)
    crash_point("templates")
    manifest = _manifest(task_plan, markers, plan, shard_records, templates_npz, opts)
    manifest = seal(manifest)
    write_json(os.path.join(out, MANIFEST), manifest)
    crash_point("manifest")
    _remove_stale_shards(out, {r.name for r in shard_records})
    shutil.rmtree(work)
    return manifest


# --- the output folder ------------------------------------------------------------------------
_REQUEST_OPTIONS = ("corpus", "fps", "source_fps", "recipe", "vertex_dtype", "tolerance_s", "allow_misaligned",
                    "shard_bytes", "units", "up", "front")  # what the output depends on (not --jobs, --force, progress)


def _request(sources: list[str], opts: PrepareOptions, task_plan: TaskPlan) -> dict:
    """The command a dataset was made by: its sources (as absolute paths, in sorted order: the
    output does not depend on their order), the options the output depends on, and a stamp of
    every input (path, size, mtime) so that a changed input is noticed."""
    return {"sources": sorted({os.path.abspath(s) for s in sources}),
            "options": {k: getattr(opts, k) for k in _REQUEST_OPTIONS},
            "inputs": {f"{t.labels[0]}{'#' + t.part if t.part else ''}": t.id for t in task_plan.tasks}}


def _differences(before: dict, now: dict) -> list[str]:
    """What differs between two requests, in words."""
    out = []
    if before["sources"] != now["sources"]:
        out.append(f"sources {' '.join(now['sources'])} instead of {' '.join(before['sources'])}")
    for k in _REQUEST_OPTIONS:
        if before["options"].get(k) != now["options"][k]:
            out.append(f"{k} {now['options'][k]!r} instead of {before['options'].get(k)!r}")
    if before.get("selection") != now.get("selection"):
        out.append("other --vertices/--regions files or contents (or none)")
    if not out and before["inputs"] != now["inputs"]:
        changed = sorted(set(before["inputs"].items()) ^ set(now["inputs"].items()))
        names = sorted({name for name, _ in changed})
        out.append(f"inputs changed since: {', '.join(names[:3])}{' …' if len(names) > 3 else ''}")
    return out


def _reconcile(folder: OutputFolder, request: dict, force: bool) -> dict | None:
    """Decide what to do with the folder's previous content: returns the finished manifest when
    the same command made it (up to date); clears fxh's own files for a rebuild; raises
    DatasetError for another command's dataset or unfinished run without ``force``."""
    if folder.previous is None:
        return None
    out = folder.path
    finished = os.path.exists(os.path.join(out, MANIFEST))
    if not finished and not os.path.isdir(os.path.join(out, WORK)):
        return None  # claimed, but nothing was written yet
    previous = folder.previous.get("request")
    differences = ["made by an earlier fxh that kept no record of its command"] if previous is None \
        else _differences(previous, request)
    if finished and not differences and not force:
        shutil.rmtree(os.path.join(out, WORK), ignore_errors=True)  # a run killed after its manifest
        return read_json(os.path.join(out, MANIFEST))[0]
    if differences and not force:
        what = "a dataset made" if finished else "an unfinished run"
        raise DatasetError(f"{out}: holds {what} by another command ({'; '.join(differences)}); rerun that "
                           "command, use another -o, or add --force to rebuild it")
    if finished or differences:
        _clear_dataset(out)
    return None


def _is_own_name(name: str) -> bool:
    """The names fxh writes in a dataset folder (what it may replace or remove there)."""
    return name in (MANIFEST, TEMPLATES) or bool(SHARD_NAME.match(name))


def _clear_dataset(out: str) -> None:
    """Remove fxh's own files from a dataset folder it owns (for --force or another command):
    the manifest first, so that a kill midway never leaves a complete-looking dataset."""
    for name in [MANIFEST] + sorted(os.listdir(out)):
        path = os.path.join(out, name)
        if _is_own_name(name) and os.path.isfile(path):
            os.remove(path)
    shutil.rmtree(os.path.join(out, WORK), ignore_errors=True)


def _is_legacy_dataset(folder: str) -> bool:
    """A dataset written before folders carried a marker: a manifest of fxh's format whose own
    checksum holds."""
    try:
        m, _ = read_json(os.path.join(folder, MANIFEST))
    except (FileNotFoundError, DatasetError):
        return False
    return isinstance(m, dict) and m.get("format") == FORMAT and m.get(CHECKSUM_FIELD) == manifest_checksum(m)


def _check_disjoint(sources: list[str], out: str) -> None:
    """The output folder must not lie inside a source folder (its files would be read as input
    on the next run) nor hold a source (a rebuild would remove it)."""
    for src in sources:
        if os.path.isdir(src) and inside(out, src):
            raise DatasetError(f"-o {out} lies inside the source folder {src}; choose an output folder outside it")
        if inside(src, out):
            raise DatasetError(f"source {src} lies inside the output folder {out}; choose another -o")


def _remove_stale_shards(out: str, keep: set[str]) -> None:
    """Shards of fxh's naming that the manifest does not list (left by an earlier plan)."""
    for name in os.listdir(out):
        if SHARD_NAME.match(name) and name not in keep:
            os.remove(os.path.join(out, name))


# --- stage 1 ----------------------------------------------------------------------------------
def _run_stage1(task_plan: TaskPlan, opts: PrepareOptions, work: str) -> list[StagedTask]:
    markers: dict[str, StagedTask] = {}
    todo = []
    for t in task_plan.tasks:
        marker = _read_record(marker_path(work, t), StagedTask.from_json)
        if marker is not None and marker.task == t.id:
            markers[t.id] = marker
        else:
            todo.append(t)
    total = sum(t.size for t in todo)
    calls = {t.id: (t, opts.corpus, work) for t in sorted(todo, key=lambda t: -t.size)}  # largest first
    with Progress("read", total, "B", opts.progress, opts.jobs) as bar:
        markers.update(run_jobs(bar, opts.jobs, run_task, calls))
    return [markers[t.id] for t in task_plan.tasks]


def _read_record(path: str, parse: Callable[[object], R]) -> R | None:
    """A record a run left in the work folder; None where there is none or it cannot be read
    (written by another fxh version, or damaged): its work is then done again."""
    try:
        with open(path, "rb") as f:
            return parse(json.loads(f.read().decode("utf-8")))
    except FileNotFoundError:
        return None
    except (UnicodeDecodeError, json.JSONDecodeError, DatasetError):
        return None


# --- planning ---------------------------------------------------------------------------------
def _plan(task_plan: TaskPlan, markers: list[StagedTask], opts: PrepareOptions, work: str,
          declared: dict[str, dict[str, str]], selection: VertexSelection) -> Plan:
    plan = Plan(selection=selection)
    plan.rejected.extend(Rejected(p.source, p.reason, p.message) for p in task_plan.problems)
    scans: dict[SequenceId, list[StagedScan]] = {}
    audio: dict[SequenceId, list[StagedAudio]] = {}
    templates: dict[str, list[StagedTemplate]] = {}
    problems: dict[tuple[SequenceId, str], list[Rejected]] = {}  # (sequence, 'scan'|'audio') → problems
    template_problems: dict[str, list[Rejected]] = {}
    for m in markers:
        for r in m.scans:
            scans.setdefault(r.sequence, []).append(r)
        for r in m.audio:
            audio.setdefault(r.sequence, []).append(r)
        for r in m.templates:
            templates.setdefault(r.subject, []).append(r)
        plan.topologies.extend(m.topologies)
        for p in m.problems:
            if p.entry in (SEQUENCE, FRAME, ARRAY):
                problems.setdefault((SequenceId(p.subject, p.seq), "scan"), []).append(p.rejected)
            elif p.entry == AUDIO:
                problems.setdefault((SequenceId(p.subject, p.seq), "audio"), []).append(p.rejected)
            elif p.entry == TEMPLATE:
                template_problems.setdefault(p.subject, []).append(p.rejected)
                plan.rejected.append(p.rejected)
            else:
                plan.rejected.append(p.rejected)

    # Templates: one per subject; the first by source path wins, the rest are reported.
    template_error: dict[str, tuple[str, str]] = {}  # subject → (reason, message)
    for subject in sorted(set(templates) | set(template_problems), key=natural_key):
        cands = sorted(templates.get(subject, []), key=lambda r: r.source)
        if not cands:
            p = template_problems[subject][0]
            template_error[subject] = ("missing_template", f"template unusable: {p.source}: {p.message}")
            continue
        chosen = cands[0]
        for other in cands[1:]:
            plan.rejected.append(Rejected(other.source, "duplicate",
                                          f"second template for {subject}; {chosen.source} is used"))
        try:
            verts, faces = _selected_template(plan, work, chosen, subject)
            try:
                space = opts.space_for(declared.get(subject, {}))
            except ValueError as exc:
                raise InputError(chosen.source, f"{subject}'s space: {exc}", "unreadable") from None
            stats = subject_stats(verts, faces, opts.recipe, chosen.source,
                                  PI_ABOUT_X if space is None else space.rotation())
            plan.spaces[subject] = space
            with np.errstate(over="ignore"):  # a float32 overflow is what the check refuses
                fault = template_fault(subject, verts, normalise(verts, stats), stats)  # validate's own check
            if fault is not None:
                raise InputError(chosen.source, fault, "degenerate_template")
            plan.stats[subject] = stats
            plan.templates[subject] = chosen
        except InputError as exc:
            template_error[subject] = (exc.reason, f"{exc.source}: {exc.message}")
            plan.rejected.append(Rejected(exc.source, exc.reason, exc.message))

    broken = sorted({r.source for r in plan.rejected if r.reason == "unreadable" and ":" not in r.source})
    damaged = f" (damaged input: {', '.join(broken)})" if broken else ""
    sequences = set(scans) | set(audio) | {s for s, _ in problems}  # the first of equal ids stays: a scan's identity
    plan.n_sequences = len(sequences)
    keys: dict[str, SequenceId] = {}
    for seq in sorted(sequences, key=lambda s: s.order):
        scan = _pick(scans.get(seq, []), plan, lambda r: (CONTAINERS.index(r.container), r.source))
        sound = _pick(audio.get(seq, []), plan, lambda r: r.source)
        scan_problems = problems.get((seq, "scan"), [])
        audio_problems = problems.get((seq, "audio"), [])
        for p in (scan_problems if scan else []) + (audio_problems if sound else []):
            plan.rejected.append(p)
        found = scan or sound
        source = found.source if found is not None else (scan_problems or audio_problems)[0].source

        def skip(reason: str, message: str, source: str = source, seq: SequenceId = seq) -> None:
            plan.skipped.append(Skipped(seq.key, seq.subject, seq.seq, reason, message, source))

        absent = [(what, probs) for what, found, probs in (("scan", scan, scan_problems),
                                                            ("audio", sound, audio_problems)) if found is None]
        if absent:  # the first problem met explains it; else it is simply not in the corpus
            what, probs = absent[0]
            if probs:
                skip(probs[0].reason, probs[0].message, probs[0].source)
            else:
                skip(f"missing_{what}", f"no {what} for {seq.subject} {seq.seq}{damaged}")
            # every other problem met with the absent parts is reported too
            plan.rejected.extend(p for _, ps in absent for p in ps if p is not (probs[0] if probs else None))
            continue
        if keys.setdefault(seq.key, seq) != seq:
            other = keys[seq.key]
            skip("duplicate", f"{seq.subject} {seq.seq} has the sample key {seq.key} of {other.subject} {other.seq}, "
                 "which is used")
            continue
        if seq.subject not in plan.templates:
            reason, message = template_error.get(seq.subject,
                                                 ("missing_template", f"no template {seq.subject} found"))
            skip(reason, message)
            continue
        t_vertices = plan.templates[seq.subject].vertices
        if scan.vertices != t_vertices:
            skip("vertex_count", f"scan has {scan.vertices} vertices, template {seq.subject} has {t_vertices}",
                 scan.source)
            continue
        if (scan.fps or opts.source_fps) != opts.source_fps:
            skip("frame_rate", f"frames at {scan.fps} fps, the dataset's source rate is {opts.source_fps} fps "
                 "(--source-fps)", scan.source)
            continue
        al = align(-(-scan.frames // opts.frame_step), sound.samples, opts.fps)
        if al.frames == 0:
            skip("misaligned", f"audio shorter than one frame ({al.audio_samples} samples at 16 kHz)",
                 sound.source)
            continue
        if not al.within(opts.tolerance_s) and not opts.allow_misaligned:
            hint = rate_hint(scan.frames, al.audio_samples, opts.source_fps, opts.tolerance_s,
                             {c.source_fps for c in corpora().values()}.union(CAPTURE_RATES))
            skip("misaligned", f"audio {al.audio_samples / SAMPLE_RATE:.3f} s vs scan "
                 f"{al.scan_frames / opts.fps:.3f} s (mismatch {al.mismatch_s:+.3f} s > {opts.tolerance_s} s){hint}",
                 sound.source)
            continue
        plan.samples.append(PlannedSample(seq, al, scan, sound))
    vocabulary = get_corpus(opts.corpus).emotions
    plan.emotions = (list(vocabulary) if vocabulary is not None
                     else sorted({s.sequence.emotion for s in plan.samples}))
    plan.samples = [replace(s, emotion=plan.emotions.index(s.sequence.emotion)) for s in plan.samples]
    return plan


def _pick(cands: list[S], plan: Plan, order: Callable[[S], tuple | str]) -> S | None:
    if not cands:
        return None
    cands = sorted(cands, key=order)
    for other in cands[1:]:
        plan.rejected.append(Rejected(other.source, "duplicate", f"same sequence as {cands[0].source}, which is used"))
    return cands[0]


def _sample_info(s: PlannedSample) -> SampleInfo:
    """What a sample's metadata member and manifest record say of it."""
    al, seq = s.alignment, s.sequence
    return SampleInfo(key=s.key, subject=seq.subject, sequence=seq.seq, sentence=seq.sentence, emotion=s.emotion,
                      intensity=seq.intensity, frames=al.frames, audio_samples=al.cropped_samples,
                      audio_aligned=(0, al.cropped_samples), scan_frames=al.scan_frames,
                      audio_samples_original=al.audio_samples, mismatch_s=al.mismatch_s)


def _sample_json(s: PlannedSample, opts: PrepareOptions) -> bytes:
    meta = SampleMeta(**_sample_info(s).shared(), fps=opts.fps, sample_rate=SAMPLE_RATE, recipe=opts.recipe,
                      vertex_encoding=opts.vertex_dtype)
    return json.dumps(meta.to_json(), sort_keys=True, separators=(",", ":")).encode()


def _sample_members(s: PlannedSample, opts: PrepareOptions, keep: np.ndarray | None = None) -> list[int]:
    t, v = s.alignment.frames, s.scan.vertices if keep is None else len(keep)
    _, vdtype = vertex_member(opts.vertex_dtype)
    sizes = [member_size(vdtype, (t, v, 3)), member_size(np.float32, (s.alignment.audio_samples,))]
    if opts.recipe == "codetalker":
        sizes.append(member_size(np.float64, (t, 4)))
    return sizes + [len(_sample_json(s, opts))]


def _assign_shards(plan: Plan, opts: PrepareOptions) -> None:
    shard, used = 0, 0
    samples = []
    for s in plan.samples:
        size = tar_bytes(_sample_members(s, opts, plan.keep))
        if used and used + size > opts.shard_bytes:
            shard, used = shard + 1, 0
        samples.append(replace(s, shard=shard))
        used += size
    plan.samples = samples


# --- stage 2 ----------------------------------------------------------------------------------
def _template_arrays(plan: Plan, work: str, record: StagedTemplate) -> tuple[np.ndarray, np.ndarray | None]:
    """A staged template's vertices (V, 3) float64 and faces (F, 3) int32 (None for none); a
    template without faces takes those of the first topology mesh (by source path) with the same
    vertex count."""
    with np.load(os.path.join(work, record.file), allow_pickle=False) as z:
        verts = z["vertices"]
        faces = z["faces"] if "faces" in z.files else None
    if faces is None:
        for topo in sorted(plan.topologies, key=lambda r: r.source):
            if topo.vertices == len(verts):
                with np.load(os.path.join(work, topo.file), allow_pickle=False) as z:
                    return verts, z["faces"]
    return verts, faces


def _selected_template(plan: Plan, work: str, record: StagedTemplate,
                       subject: str) -> tuple[np.ndarray, np.ndarray | None]:
    """A staged template's vertices and faces (``_template_arrays``) with only the kept vertices
    (``plan.selection``), faces re-indexed; sets ``plan.keep``, ``plan.regions`` and
    ``plan.mesh_faces``. InputError (one line naming the subset or region file) where the
    selection does not fit the template's mesh."""
    verts, faces = _template_arrays(plan, work, record)
    what = f"template {subject} ({record.source})"
    keep = plan.selection.kept(len(verts), what)
    regions = plan.selection.region_indices(len(verts), what)
    kept = faces if keep is None else subset_faces(faces, keep, len(verts))
    if plan.keep is None and plan.regions is None:  # the first template accepted: the same for every other
        plan.keep, plan.regions = keep, regions
        plan.mesh_faces = (0, 0) if faces is None else (len(faces), len(kept))
    return (verts, faces) if keep is None else (verts[keep], kept)


def _templates_npz(plan: Plan, work: str, opts: PrepareOptions) -> bytes:
    arrays: dict[str, np.ndarray] = {}
    shared = None
    for subject in sorted(plan.templates, key=natural_key):
        verts, faces = _selected_template(plan, work, plan.templates[subject], subject)
        faces = np.zeros((0, 3), np.int32) if faces is None else faces
        arrays[f"{subject}.raw"] = verts
        arrays[f"{subject}.normalised"] = normalise(verts, plan.stats[subject])
        if shared is None:
            shared = faces
            arrays["faces"] = faces
        elif not np.array_equal(faces, shared):
            arrays[f"{subject}.faces"] = faces
    if shared is None:
        arrays["faces"] = np.zeros((0, 3), np.int32)
    for name, indices in (plan.regions or {}).items():
        arrays[REGION_ARRAY.format(name)] = indices
    return npz_bytes(arrays)


def _plan_hash(plan: Plan, opts: PrepareOptions, templates_npz: bytes) -> str:
    doc = {"opts": {k: v for k, v in asdict(opts).items() if k not in ("jobs", "force", "progress")
                    and not (k in ("units", "up", "front") and v is None)},  # as before they were options
           "samples": [s.to_json() for s in plan.samples],
           "emotions": plan.emotions,
           "templates": hashlib.sha256(templates_npz).hexdigest(), "version": __version__}
    known = get_corpus(opts.corpus).space
    spaces = {k: v.to_json() for k, v in plan.spaces.items() if v is not None and v != known}
    if spaces:  # a table's declarations (the default path hashes as before they were made)
        doc["spaces"] = spaces
    if plan.selection.digest():
        doc["selection"] = plan.selection.digest()
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _shard_record_path(work: str, name: str) -> str:
    return os.path.join(work, "shards", name + ".json")


def _run_stage2(plan: Plan, opts: PrepareOptions, work: str, out: str, templates_npz: bytes) -> list[WrittenShard]:
    plan_hash = _plan_hash(plan, opts, templates_npz)
    n_shards = (plan.samples[-1].shard + 1) if plan.samples else 0
    jobs: list[tuple[int, list[PlannedSample]]] = [(i, [s for s in plan.samples if s.shard == i])
                                                   for i in range(n_shards)]
    records: dict[int, WrittenShard] = {}
    todo = []
    for i, samples in jobs:
        name = SHARD_PATTERN.format(i)
        rec = _read_record(_shard_record_path(work, name), WrittenShard.from_json)
        if rec is not None and rec.plan == plan_hash and os.path.exists(os.path.join(out, name)):
            records[i] = rec
            continue
        todo.append((i, samples))
    total = sum(s.alignment.frames for _, samples in todo for s in samples)
    with np.load(io.BytesIO(templates_npz), allow_pickle=False) as z:
        tdata = {k: z[k] for k in z.files}
    calls = {i: (i, samples, plan.stats, tdata, opts, work, out, plan_hash, plan.keep) for i, samples in todo}
    with Progress("write", total, "frames", opts.progress, opts.jobs) as bar:
        records.update(run_jobs(bar, opts.jobs, write_shard, calls))
    return [records[i] for i in range(n_shards)]


def _raw_frames(scan: StagedScan, work: str, step: int, t: int, keep: np.ndarray | None = None) -> np.ndarray:
    """The first t kept frames (every ``step``-th) of a staged scan: (t, V, 3) float32 raw units,
    a memory map of the staged copy, or the rows of a frame stack read in place; only the
    vertices ``keep`` (sorted indices, None: all) where given."""
    frames = np.load(os.path.join(work, scan.file), mmap_mode="r", allow_pickle=False)  # an absolute file stays
    if scan.rows:
        frames = frames[np.asarray(scan.rows[::step][:t])].reshape(t, scan.vertices, 3)
    else:
        frames = frames[::step][:t]
    return frames if keep is None else frames[:, keep]


def _vertex_chunks(raw: np.ndarray, t: int, st: SubjectStats, per_frame: np.ndarray | None, ref: np.ndarray,
                   vdtype: np.dtype, max_err: list[float], progress=None):
    """The normalised vertices of a sample's first t frames, in chunks of ``_CHUNK_FRAMES``; as
    float16 offsets from ``ref`` where ``vdtype`` is float16 (the largest round-trip error in
    ``max_err[0]``)."""
    for i in range(0, t, _CHUNK_FRAMES):
        chunk = raw[i:i + _CHUNK_FRAMES]
        pf = None if per_frame is None else per_frame[i:i + _CHUNK_FRAMES]
        v = normalise(chunk, st, pf)
        if vdtype == np.float16:
            off = (v.astype(np.float64) - ref).astype(np.float16)
            back = (ref + off.astype(np.float64)).astype(np.float32)
            max_err[0] = max(max_err[0], float(np.abs(back.astype(np.float64) - v).max()))
            v = off
        if progress:
            progress(len(chunk))
        yield v


def _encoded_vertices(raw: np.ndarray, t: int, st: SubjectStats, per_frame: np.ndarray | None, ref: np.ndarray,
                      vdtype: np.dtype, max_err: list[float], progress=None) -> np.ndarray:
    """A sample's (t, V, 3) vertices as its shard member holds them (``_vertex_chunks``), whole:
    checked against validate's bounds before a byte of the sample is written."""
    out = np.empty((t, raw.shape[1], 3), vdtype)
    for i, chunk in zip(range(0, t, _CHUNK_FRAMES), _vertex_chunks(raw, t, st, per_frame, ref, vdtype, max_err,
                                                                   progress), strict=True):
        out[i:i + len(chunk)] = chunk
    return out


def write_shard(index: int, samples: list[PlannedSample], stats: dict[str, SubjectStats], templates: dict,
                opts: PrepareOptions, work: str, out: str, plan_hash: str, keep: np.ndarray | None = None,
                progress=None) -> WrittenShard:
    """Write one shard (atomically) and its resume record; returns the record. A sample whose
    content validate would refuse (``fxh_data.dataset.validate.sample_faults``: vertices beyond the
    normalised bound, non-finite or out-of-range audio, …) is not written: the record lists it as
    skipped, with the first fault as its reason. ``keep``: the vertices kept of every frame (sorted
    indices; None: all)."""
    name = SHARD_PATTERN.format(index)
    writer = ShardWriter(os.path.join(out, name))
    vname, vdtype = vertex_member(opts.vertex_dtype)
    entries = []
    skipped = []
    max_err = [0.0]
    try:
        for s in samples:
            st = stats[s.sequence.subject]
            t = s.alignment.frames
            raw = _raw_frames(s.scan, work, opts.frame_step, t, keep)
            faces = templates.get(f"{s.sequence.subject}.faces", templates["faces"])
            members: dict[str, Member] = {}
            per_frame = None
            if opts.recipe == "codetalker":
                per_frame = np.concatenate([frame_stats(raw[i:i + _CHUNK_FRAMES], faces, st.rotation)
                                            for i in range(0, t, _CHUNK_FRAMES)])
            template = templates[f"{s.sequence.subject}.normalised"]
            sample_err = [0.0]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # what the bounds then refuse
                vertices = _encoded_vertices(raw, t, st, per_frame, template.astype(np.float64), vdtype, sample_err,
                                             progress)
            # the whole recording (upstream encodes all of it); the aligned span is in the metadata
            audio = np.load(os.path.join(work, s.audio.file), mmap_mode="r")
            faults = sample_faults(vname, vertices, template, audio, per_frame)
            if faults:
                f = faults[0]
                skipped.append(Skipped(s.key, s.sequence.subject, s.sequence.seq, f.reason,
                                       f"{f.member}: {f.message}; validate would refuse it, not written",
                                       s.audio.source if f.member == AUDIO_MEMBER else s.scan.source))
                continue
            max_err[0] = max(max_err[0], sample_err[0])
            # the writer's index entries are ShardWriter's own dicts: parsed, not trusted
            members[vname] = Member.from_json(writer.add_array(f"{s.key}.{vname}", vdtype, vertices.shape,
                                                               [vertices]))
            members[AUDIO_MEMBER] = Member.from_json(writer.add_array(f"{s.key}.{AUDIO_MEMBER}", np.float32,
                                                                      audio.shape, [audio]))
            if per_frame is not None:
                members[FRAMESTATS] = Member.from_json(writer.add_array(f"{s.key}.{FRAMESTATS}", np.float64,
                                                                        per_frame.shape, [per_frame]))
            meta = _sample_json(s, opts)
            members[META] = Member.from_json(writer.add(f"{s.key}.{META}", len(meta), [meta]))
            entries.append(SampleRecord(**_sample_info(s).shared(), shard=name, members=members,
                                        first_frame=s.scan.first_frame))
        sha, size = writer.close()
    except BaseException:
        writer.abort()
        raise
    record = WrittenShard(name, sha, size, tuple(entries), plan_hash,
                          max_err[0] if vdtype == np.float16 else None, tuple(skipped))
    write_json(_shard_record_path(work, name), record.to_json())
    crash_point("shard")
    for s in samples:  # staged copies are no longer needed once their shard is final
        for f in [s.audio.file] + ([s.scan.file] if s.scan.staged_copy else []):
            if os.path.exists(os.path.join(work, f)):
                os.remove(os.path.join(work, f))
    return record


# --- manifest ---------------------------------------------------------------------------------
def _manifest(task_plan: TaskPlan, markers: list[StagedTask], plan: Plan, shard_records: list[WrittenShard],
              templates_npz: bytes, opts: PrepareOptions) -> dict:
    samples = [e for r in shard_records for e in r.samples]
    skipped = plan.skipped + [k for r in shard_records for k in r.skipped]  # planned, then refused by the bounds
    written = {e.key for e in samples}
    planned = [s for s in plan.samples if s.key in written]
    f16 = [r.float16_max_error for r in shard_records if r.float16_max_error is not None]
    triples = [(e.key, e.subject, e.sentence) for e in samples]
    presets = get_corpus(opts.corpus).split_presets
    given_names = sorted({s.split for s in planned if s.split})
    given = ({GIVEN_SPLIT: {n: [s.key for s in planned if s.split == n] for n in given_names}}
             if given_names else {})
    inputs = sorted((i for m in markers for i in m.inputs), key=lambda i: i.path)
    ignored = list(task_plan.ignored.values())
    for m in markers:
        if m.ignored_count:
            ignored.append(Ignored(m.inputs[0].path, m.ignored_count, tuple(m.ignored)))
    ignored.sort(key=lambda r: r.source)
    by_key = {s.key: s for s in planned}
    subjects = {}
    for subject in sorted(plan.templates, key=natural_key):
        subjects[subject] = {"template_source": plan.templates[subject].source,
                             "vertices": plan.templates[subject].vertices,
                             "samples": sum(1 for e in samples if e.subject == subject),
                             "space": None if plan.spaces.get(subject) is None else plan.spaces[subject].to_json()}
    spaces = {json.dumps(v["space"]) for v in subjects.values()}
    return {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "tool": {"name": "fxh", "version": __version__},
        "corpus": opts.corpus,
        "synthetic": task_plan.synthetic or any(m.synthetic for m in markers),
        "fps": opts.fps,
        "source_fps": opts.source_fps,
        "sample_rate": SAMPLE_RATE,
        "samples_per_frame": SAMPLE_RATE // opts.fps if SAMPLE_RATE % opts.fps == 0 else SAMPLE_RATE / opts.fps,
        "vertices": samples[0].members[vertex_member(opts.vertex_dtype)[0]].shape[1] if samples else 0,
        "vertex_encoding": opts.vertex_dtype,
        "float16_max_error": max(f16) if f16 else None,
        # the dataset's units and axes where its subjects share them (else null: see each subject's)
        "space": json.loads(next(iter(spaces))) if len(spaces) == 1 else None,
        "normalisation": {"recipe": opts.recipe,
                          "subjects": {k: plan.stats[k].to_json() for k in subjects}},
        "alignment": {"tolerance_s": opts.tolerance_s, "allow_misaligned": opts.allow_misaligned,
                      "crop": "T = min(scan frames, floor(audio samples · fps / 16000)); audio cropped to "
                               "floor(T · 16000 / fps) samples",
                      "frame_step": opts.frame_step},
        "templates": {"file": TEMPLATES, "size": len(templates_npz),
                      "sha256": hashlib.sha256(templates_npz).hexdigest()},
        "subjects": subjects,
        "samples": [e.to_json() for e in samples],
        "shards": [r.entry.to_json() for r in shard_records],
        "emotions": plan.emotions,
        "intensities": sorted({e.intensity for e in samples if e.intensity is not None}),
        "splits": {**given, **splits_for(triples, presets)},
        "default_split": next(iter(given), None) or default_preset(triples, presets),
        "counts": {"input_sequences": plan.n_sequences, "written": len(samples), "skipped": len(skipped)},
        "skipped": [r.to_json() for r in skipped],
        "rejected": [r.to_json() for r in sorted(plan.rejected, key=lambda r: (r.source, r.reason))],
        "ignored": [r.to_json() for r in ignored],
        "provenance": {
            "inputs": [i.to_json() for i in inputs],
            "sequences": {k: {"scan": s.scan.source, "audio": s.audio.source,
                              "template": plan.templates[s.sequence.subject].source} for k, s in by_key.items()},
        },
        **_selection_json(plan, subjects),
    }


def _selection_json(plan: Plan, subjects: dict) -> dict:
    """The manifest's ``vertex_subset`` and ``regions``, each only where given (and used)."""
    sel, out = plan.selection, {}
    if sel.subset is not None and plan.keep is not None and subjects:
        out["vertex_subset"] = VertexSubsetRecord(sel.subset.path, sel.subset.sha256, sel.subset.form,
                                                  plan.templates[next(iter(subjects))].vertices, len(plan.keep),
                                                  *plan.mesh_faces).to_json()
    if sel.regions is not None and plan.regions is not None:
        lists = {name: RegionList(f.path, f.sha256, len(plan.regions[name]), REGION_ARRAY.format(name))
                 for name, f in sel.regions.items()}
        out["regions"] = RegionsRecord(sel.regions_folder, sel.indexing, **lists).to_json()
    return out
