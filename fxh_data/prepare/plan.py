"""Planning: the staged items of every stage-1 marker → the samples to write, in which shard, and
the report of every sequence and input not used (``plan``); the templates the dataset keeps
(``template_arrays``, ``templates.npz``'s arrays) and the hash of the plan that stage 2's
records are written for (``plan_hash``).

Planning is deterministic and sees only the markers, never the order of the sources, archive vs
folder, or ``--jobs``. Each staged template is read once, here: the plan keeps the vertices,
faces and normalised vertices of every template it accepts (``Plan.meshes``), and each sample's
metadata member once it is built for its size (``Plan.metas``).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import TypeVar

import numpy as np

from fxh_data import __version__
from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    FRAME,
    PI_ABOUT_X,
    SEQUENCE,
    TEMPLATE,
    CorpusSpace,
    SequenceId,
    corpora,
    get_corpus,
    natural_key,
)
from fxh_data.dataset.records import (
    CONTAINERS,
    PlannedSample,
    Rejected,
    SampleInfo,
    SampleMeta,
    Skipped,
    StagedAudio,
    StagedScan,
    StagedTask,
    StagedTemplate,
)
from fxh_data.dataset.shards import member_size, tar_bytes, vertex_member
from fxh_data.dataset.validate import template_fault
from fxh_data.errors import InputError
from fxh_data.motion.channels import ChannelSet, order_into
from fxh_data.motion.representation import UNNAMED_TOPOLOGY, Representation
from fxh_data.prepare.align import CAPTURE_RATES, SAMPLE_RATE, align, rate_hint
from fxh_data.prepare.normalize import SubjectStats, normalise, subject_stats
from fxh_data.prepare.options import PrepareOptions
from fxh_data.prepare.stage import TaskPlan
from fxh_data.prepare.subset import REGION_ARRAY, VertexSelection, subset_faces

VIDEO_SUFFIXES = (".mov",)  # a video's audio track (a Live Link Face take's) gives way to an audio file's
S = TypeVar("S", StagedScan, StagedAudio)


@dataclass(frozen=True, eq=False)
class TemplateMesh:
    """A subject's template as the dataset keeps it: ``raw`` (V, 3) float64 vertices in the
    corpus' units (only the kept ones), ``faces`` (F, 3) int32 indexing them (None for a mesh
    without faces), ``normalised`` (V, 3) float32 under the subject's statistics."""

    raw: np.ndarray
    faces: np.ndarray | None
    normalised: np.ndarray


@dataclass
class Plan:
    """What planning decided: the samples to write (in order, each with its shard once
    ``assign_shards`` ran), the sequences skipped and inputs rejected, and what the dataset keeps
    of every subject."""

    samples: list[PlannedSample] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    rejected: list[Rejected] = field(default_factory=list)
    templates: dict[str, StagedTemplate] = field(default_factory=dict)  # by subject
    meshes: dict[str, TemplateMesh] = field(default_factory=dict)  # by subject: its template, read once
    topologies: list[StagedTemplate] = field(default_factory=list)  # meshes lending faces to templates without
    stats: dict[str, SubjectStats] = field(default_factory=dict)
    spaces: dict[str, CorpusSpace | None] = field(default_factory=dict)  # by subject: its declared space
    n_sequences: int = 0
    emotions: list[str] = field(default_factory=list)  # the emotion vocabulary: the conditioning one-hot's order
    selection: VertexSelection = field(default_factory=VertexSelection)  # --vertices and --regions
    keep: np.ndarray | None = None  # the sorted vertex indices kept of every mesh (None: all)
    regions: dict[str, np.ndarray] | None = None  # region name → indices into the kept vertices
    mesh_faces: tuple[int, int] = (0, 0)  # faces of the first template's mesh: all of them, and those kept
    metas: dict[str, bytes] = field(default_factory=dict)  # by sample key: its metadata member (assign_shards)
    # what the samples' motion is: that of the first sample planned (None: no sample)
    representation: Representation | None = None
    # FLAME parameters: each subject's shape coefficients (S,), those of its first sample planned
    shapes: dict[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def channels(self) -> bool:
        """Whether the dataset's motion is weights or parameters (channels), not vertices."""
        return self.representation is not None and not self.representation.is_vertices


def make_plan(task_plan: TaskPlan, markers: list[StagedTask], opts: PrepareOptions, work: str,
              declared: dict[str, dict[str, str]], selection: VertexSelection) -> Plan:
    """Plan the dataset from stage 1's ``markers`` (in task order): one template per subject (the
    first by source path), one scan and one audio per sequence, each sequence a ``PlannedSample``
    or ``Skipped`` with its reason, every input not used ``Rejected``; ``declared``: each subject's
    space cells (``Corpus.declared_spaces``), ``selection``: ``--vertices`` and ``--regions``."""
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
                normalised = normalise(verts, stats)
                fault = template_fault(subject, verts, normalised, stats)  # validate's own check
            if fault is not None:
                raise InputError(chosen.source, fault, "degenerate_template")
            plan.stats[subject] = stats
            plan.templates[subject] = chosen
            plan.meshes[subject] = TemplateMesh(verts, faces, normalised)
        except InputError as exc:
            template_error[subject] = (exc.reason, f"{exc.source}: {exc.message}")
            plan.rejected.append(Rejected(exc.source, exc.reason, exc.message))

    broken = sorted({r.source for r in plan.rejected if r.reason == "unreadable" and ":" not in r.source})
    damaged = f" (damaged input: {', '.join(broken)})" if broken else ""
    topology = get_corpus(opts.corpus).topology or UNNAMED_TOPOLOGY
    sequences = set(scans) | set(audio) | {s for s, _ in problems}  # the first of equal ids stays: a scan's identity
    plan.n_sequences = len(sequences)
    keys: dict[str, SequenceId] = {}
    for seq in sorted(sequences, key=lambda s: s.order):
        scan = _pick(scans.get(seq, []), plan, lambda r: (CONTAINERS.index(r.container), r.source))
        sound = _pick(audio.get(seq, []), plan, lambda r: (r.source.lower().endswith(VIDEO_SUFFIXES), r.source))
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
        if not scan.motion and seq.subject not in plan.templates:
            reason, message = template_error.get(seq.subject,
                                                 ("missing_template", f"no template {seq.subject} found"))
            skip(reason, message)
            continue
        t_vertices = 0 if scan.motion else plan.templates[seq.subject].vertices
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
        rep = scan.representation or Representation.vertices_of(scan.vertices, topology)
        plan.representation = plan.representation or rep
        try:
            columns = _columns(plan.representation, rep, scan.source)
        except InputError as exc:
            skip(exc.reason, exc.message, scan.source)
            continue
        if scan.shape is not None and plan.shapes.setdefault(seq.subject, scan.shape) != scan.shape:
            first = next(s.key for s in plan.samples if s.sequence.subject == seq.subject)
            skip("representation", f"its FLAME shape differs from that of {seq.subject}'s first sample {first}; a "
                 "subject has one shape", scan.source)
            continue
        plan.samples.append(PlannedSample(seq, al, scan, sound, columns=columns))
    if plan.representation is not None and plan.representation.is_vertices:  # the vertices kept, named
        kept = plan.representation.vertices if plan.keep is None else len(plan.keep)
        plan.representation = Representation.vertices_of(kept, topology if plan.keep is None else UNNAMED_TOPOLOGY)
    vocabulary = get_corpus(opts.corpus).emotions
    plan.emotions = (list(vocabulary) if vocabulary is not None
                     else sorted({s.sequence.emotion for s in plan.samples}))
    plan.samples = [replace(s, emotion=plan.emotions.index(s.sequence.emotion)) for s in plan.samples]
    return plan


def _columns(dataset: Representation, rep: Representation, source: str) -> tuple[int, ...] | None:
    """Whether a sample's motion ``rep`` fits the ``dataset``'s representation (that of the first
    sample planned): None where it is the same (or both are vertices: the template checks see to
    their count); for the same channels declared in another order (a custom set), the sample's
    column of each of the dataset's channels. InputError (reason 'representation', one line) for
    any other representation."""
    if dataset == rep or (dataset.is_vertices and rep.is_vertices):
        return None
    if dataset.kind == rep.kind and not dataset.is_vertices:
        same = replace(rep, channels=dataset.channels) == dataset
        try:
            columns = order_into(rep.channels, ChannelSet(dataset.channel_set or dataset.model, dataset.channels),
                                 source)
        except InputError as exc:
            if same:
                raise InputError(source, f"{exc.message}, the dataset's channels (those of its first sample)",
                                 "representation") from None
        else:
            if same:
                return tuple(columns)
    raise InputError(source, f"its motion is {rep.describe()}, the dataset's (its first sample's) is "
                     f"{dataset.describe()}; a dataset has one representation", "representation")


def _pick(cands: list[S], plan: Plan, order: Callable[[S], tuple | str]) -> S | None:
    if not cands:
        return None
    cands = sorted(cands, key=order)
    for other in cands[1:]:
        plan.rejected.append(Rejected(other.source, "duplicate", f"same sequence as {cands[0].source}, which is used"))
    return cands[0]


def sample_info(s: PlannedSample) -> SampleInfo:
    """What a sample's metadata member and manifest record say of it."""
    al, seq = s.alignment, s.sequence
    return SampleInfo(key=s.key, subject=seq.subject, sequence=seq.seq, sentence=seq.sentence, emotion=s.emotion,
                      intensity=seq.intensity, frames=al.frames, audio_samples=al.cropped_samples,
                      audio_aligned=(0, al.cropped_samples), scan_frames=al.scan_frames,
                      audio_samples_original=al.audio_samples, mismatch_s=al.mismatch_s)


def sample_json(s: PlannedSample, opts: PrepareOptions, representation: Representation | None = None) -> bytes:
    """A sample's metadata member (``<key>.json``): its ``SampleMeta``, compact, keys sorted;
    ``representation``: the dataset's, for a motion of weights or parameters (None for vertices)."""
    meta = SampleMeta(**sample_info(s).shared(), fps=opts.fps, sample_rate=SAMPLE_RATE, recipe=opts.recipe,
                      vertex_encoding=opts.vertex_dtype, representation=representation)
    return json.dumps(meta.to_json(), sort_keys=True, separators=(",", ":")).encode()


def _member_sizes(s: PlannedSample, opts: PrepareOptions, meta: bytes, keep: np.ndarray | None = None) -> list[int]:
    """The data sizes (bytes) of a sample's shard members, its metadata member ``meta`` last."""
    t, v = s.alignment.frames, s.scan.vertices if keep is None else len(keep)
    _, vdtype = vertex_member(opts.vertex_dtype)
    motion = (member_size(np.float32, (t, s.scan.representation.width)) if s.scan.motion
              else member_size(vdtype, (t, v, 3)))
    sizes = [motion, member_size(np.float32, (s.alignment.audio_samples,))]
    if opts.recipe == "codetalker":
        sizes.append(member_size(np.float64, (t, 4)))
    return sizes + [len(meta)]


def assign_shards(plan: Plan, opts: PrepareOptions) -> None:
    """Pack the planned samples, in order, into shards of at most ``opts.shard_bytes`` (a sample
    larger than that fills one alone); builds each sample's metadata member (``plan.metas``)."""
    shard, used = 0, 0
    samples = []
    for s in plan.samples:
        plan.metas[s.key] = sample_json(s, opts, plan.representation if plan.channels else None)
        size = tar_bytes(_member_sizes(s, opts, plan.metas[s.key], plan.keep))
        if used and used + size > opts.shard_bytes:
            shard, used = shard + 1, 0
        samples.append(replace(s, shard=shard))
        used += size
    plan.samples = samples


def _staged_mesh(plan: Plan, work: str, record: StagedTemplate) -> tuple[np.ndarray, np.ndarray | None]:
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
    """A staged template's vertices and faces (``_staged_mesh``) with only the kept vertices
    (``plan.selection``), faces re-indexed; sets ``plan.keep``, ``plan.regions`` and
    ``plan.mesh_faces``. InputError (one line naming the subset or region file) where the
    selection does not fit the template's mesh."""
    verts, faces = _staged_mesh(plan, work, record)
    what = f"template {subject} ({record.source})"
    keep = plan.selection.kept(len(verts), what)
    regions = plan.selection.region_indices(len(verts), what)
    kept = faces if keep is None else subset_faces(faces, keep, len(verts))
    if plan.keep is None and plan.regions is None:  # the first template accepted: the same for every other
        plan.keep, plan.regions = keep, regions
        plan.mesh_faces = (0, 0) if faces is None else (len(faces), len(kept))
    return (verts, faces) if keep is None else (verts[keep], kept)


def template_arrays(plan: Plan) -> dict[str, np.ndarray]:
    """The arrays of ``templates.npz`` (README, "The dataset format"), from the templates the plan
    read: ``<S>.raw``, ``<S>.normalised`` per subject, ``faces`` (the first subject's; ``<S>.faces``
    for a subject whose faces differ; (0, 3) for a dataset without meshes), each region's indices,
    and for FLAME parameters each subject's shape coefficients ``<S>.shape`` (S,) float32."""
    arrays: dict[str, np.ndarray] = {}
    shared = None
    for subject in sorted(plan.templates, key=natural_key):
        mesh = plan.meshes[subject]
        faces = np.zeros((0, 3), np.int32) if mesh.faces is None else mesh.faces
        arrays[f"{subject}.raw"] = mesh.raw
        arrays[f"{subject}.normalised"] = mesh.normalised
        if shared is None:
            shared = faces
            arrays["faces"] = faces
        elif not np.array_equal(faces, shared):
            arrays[f"{subject}.faces"] = faces
    if shared is None:
        arrays["faces"] = np.zeros((0, 3), np.int32)
    for subject in sorted(plan.shapes, key=natural_key):
        arrays[f"{subject}.shape"] = np.asarray(plan.shapes[subject], np.float32)
    for name, indices in (plan.regions or {}).items():
        arrays[REGION_ARRAY.format(name)] = indices
    return arrays


def plan_hash(plan: Plan, opts: PrepareOptions, templates_npz: bytes) -> str:
    """The hash of what stage 2 writes (the samples and their placement, the options the bytes
    depend on, the templates, fxh's version): a shard record of another plan is rewritten."""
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
