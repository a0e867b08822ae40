"""A prepared dataset made from another: the same samples, splits, audio and identity, the motion
replaced (``derive_dataset``: what ``fxh-data decode`` and ``fxh-data fit`` write).

Each sample's new motion (``transform(sample)``: (T, V, 3) vertices or (T, C) weights or
parameters, T the source sample's frames) is staged in the output folder's work folder beside
the source's whole recording; the samples are then planned exactly as the source recorded them
(identity, lengths, alignment, given split, emotion index) and written through prepare's own
shard writer and manifest builder (``fxh_data.prepare.write``, ``fxh_data.prepare.manifest_build``),
with the manifest's ``derivation`` saying how. The output folder follows prepare's rules
(``fxh_data.io.outdir``): new, empty or a dataset folder of fxh's; an existing dataset there is
replaced only with ``force``. Not resumable: an interrupted run (one killed before it wrote its
manifest) starts again, without ``force``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fxh_data.corpora import Identity, SequenceId, natural_key
from fxh_data.dataset.manifest import MANIFEST, manifest_record, seal
from fxh_data.dataset.reader import PreparedDataset, Sample
from fxh_data.dataset.records import (
    MOTION_CONTAINER,
    Derivation,
    InputFile,
    Manifest,
    PlannedSample,
    StagedAudio,
    StagedScan,
    StagedTask,
    StagedTemplate,
)
from fxh_data.dataset.shards import npy_header
from fxh_data.dataset.validate import Report, template_fault, validate
from fxh_data.errors import DatasetError, InputError
from fxh_data.io.archive import digest_file
from fxh_data.io.atomic import npz_bytes, write_bytes, write_json
from fxh_data.io.outdir import OutputFolder, inside
from fxh_data.motion.representation import Representation
from fxh_data.prepare.align import Alignment
from fxh_data.prepare.folder import WORK, clear_dataset, is_legacy_dataset, is_own_name
from fxh_data.prepare.manifest_build import TEMPLATES, build_manifest
from fxh_data.prepare.normalize import subject_stats
from fxh_data.prepare.options import PrepareOptions
from fxh_data.prepare.plan import Plan, TemplateMesh, assign_shards, plan_hash, template_arrays
from fxh_data.prepare.splits import GIVEN_SPLIT
from fxh_data.prepare.stage import TaskPlan, shape_coefficients
from fxh_data.prepare.write import write_shards

DERIVED_RECIPE = "none"  # a derived dataset's motion is stored as the transform gave it


@dataclass(frozen=True)
class DeriveResult:
    """What ``derive_dataset`` wrote: the new dataset's ``manifest`` (as written, its
    ``derivation`` filled in) and ``validate``'s ``report`` of it (every check passed)."""

    manifest: Manifest
    report: Report


def derive_dataset(source: PreparedDataset, out: str | os.PathLike, representation: Representation,
                   transform: Callable[[Sample], np.ndarray], derivation: Derivation, *,
                   template: Callable[[str], np.ndarray] | None = None, faces: np.ndarray | None = None,
                   shapes: Callable[[str], np.ndarray] | None = None, force: bool = False,
                   shard_bytes: int | None = None, jobs: int = 1, progress: bool = False) -> DeriveResult:
    """Write into ``out`` a new prepared dataset of ``source``'s samples whose motion is
    ``transform(sample)``: (T, V, 3) float vertices where ``representation`` is of vertices (V its
    ``vertices``), else (T, C) float weights or parameters in the order of its ``channels``; T is
    the sample's frames. A fit's transform may return (motion, residual): each frame's residual
    (T,) (metres, RMS over the vertices), recorded per sample in the manifest's
    ``derivation.residual`` (then ``derivation.residual`` is None as given). A vertex dataset
    needs each subject's rest mesh, ``template(subject)`` (V, 3) in the transform's units, and
    may share ``faces`` (F, 3) (None: none); its recipe is ``none`` (stored as given). FLAME
    parameters that keep S > 0 shape coefficients need each subject's, ``shapes(subject)`` (S,).
    ``derivation`` is recorded as the manifest's ``derivation`` (its ``source_manifest_sha256``
    must be ``source``'s). ``shard_bytes``: the largest shard (default
    the source's largest, at least prepare's default); ``jobs``: shards written at once.

    A sample whose motion breaks validate's bounds (non-finite, a weight outside the declared
    range) is skipped with its reason, as prepare does; the dataset written is validated.
    DatasetError (one line) for an ``out`` that cannot be used (another's folder, a dataset
    without ``force``, inside or holding the source), a transform's array of the wrong shape (naming
    the sample) or a missing template."""
    out = os.fspath(out)
    m = source.manifest
    if derivation.source_manifest_sha256 != m.manifest_sha256:
        raise DatasetError(f"derivation: source_manifest_sha256 {derivation.source_manifest_sha256} is not "
                           f"{source.folder}'s ({m.manifest_sha256})")
    try:
        representation.check("representation")
    except DatasetError as exc:
        raise DatasetError(f"{out}: {exc}") from None
    if representation.is_vertices and template is None:
        raise DatasetError(f"{out}: a dataset of vertices needs each subject's template (template=)")
    if representation.shape and shapes is None:
        raise DatasetError(f"{out}: FLAME parameters keeping {representation.shape} shape coefficients need each "
                           "subject's (shapes=)")
    if inside(out, source.folder) or inside(source.folder, out):
        raise DatasetError(f"-o {out}: the derived dataset must lie outside its source {source.folder} (and not "
                           "hold it)")
    default = PrepareOptions.shard_bytes
    opts = PrepareOptions(corpus=m.corpus, fps=m.fps, source_fps=m.fps, recipe=DERIVED_RECIPE,
                          tolerance_s=m.alignment.get("tolerance_s", PrepareOptions.tolerance_s),
                          allow_misaligned=bool(m.alignment.get("allow_misaligned", False)),
                          shard_bytes=shard_bytes or max([default] + [sh.size for sh in m.shards]), jobs=jobs,
                          progress=progress)
    request = {"derive": {"source": os.path.abspath(source.folder), "source_manifest_sha256": m.manifest_sha256,
                          "derivation": derivation.to_json(), "representation": representation.to_json()}}
    with OutputFolder(out, "dataset", legacy=is_legacy_dataset) as folder:
        if folder.previous is not None and any(is_own_name(n) or n == WORK for n in os.listdir(out)):
            # a finished dataset is replaced only with force; a run killed before its manifest, at once
            if not force and os.path.exists(os.path.join(out, MANIFEST)):
                raise DatasetError(f"{out}: holds an fxh dataset already; force=True (--force) replaces it")
            clear_dataset(out)
        folder.write_marker(request)
        folder.clear_partials(is_own_name)
        work = os.path.join(out, WORK)
        try:
            manifest = _write(source, out, work, representation, transform, derivation, template, faces, shapes,
                              opts)
        except BaseException:
            clear_dataset(out)
            os.remove(folder.marker)
            folder.remove_if_created()
            raise
        shutil.rmtree(work)
    report = validate(out)
    if not report.ok:  # the writer's bug, not the user's: it must show
        raise RuntimeError(f"{out}: the derived dataset does not validate: {report.errors[0]}")
    return DeriveResult(manifest, report)


def _write(source: PreparedDataset, out: str, work: str, representation: Representation,
           transform: Callable[[Sample], np.ndarray], derivation: Derivation,
           template: Callable[[str], np.ndarray] | None, faces: np.ndarray | None,
           shapes: Callable[[str], np.ndarray] | None, opts: PrepareOptions) -> Manifest:
    """Stage every sample's new motion and audio, plan them as the source recorded them, write
    the shards, templates.npz and the manifest (sealed, with the derivation); returns the manifest."""
    m = source.manifest
    for sub in ("raw", "audio"):
        os.makedirs(os.path.join(work, sub), exist_ok=True)
    label = f"{os.path.basename(os.path.normpath(source.folder))}/{MANIFEST}"
    given = {k: name for name, keys in m.splits.get(GIVEN_SPLIT, {}).items() for k in keys}
    plan = Plan(representation=representation)
    residual: dict[str, tuple[float, ...]] = {}
    for rec in m.samples:
        sample = source[rec.key]
        motion = transform(sample)
        if isinstance(motion, tuple):
            motion, frames = motion
            residual[rec.key] = _residual(rec.key, frames, rec.frames)
        motion = np.asarray(motion)
        want = ((rec.frames, representation.vertices, 3) if representation.is_vertices
                else (rec.frames, representation.width))
        if motion.shape != want or motion.dtype.kind not in "fiu":
            raise DatasetError(f"{rec.key}: the transform gave {motion.dtype} {motion.shape}, expected {want} numbers")
        scan_file = os.path.join(work, "raw", f"{rec.key}.npy")
        with np.errstate(over="ignore", invalid="ignore"):  # what the writer's bounds then refuse
            data = motion.astype("<f4")
        write_bytes(scan_file, npy_header(np.float32, data.shape) + data.tobytes(), durable=False)
        audio_file = os.path.join(work, "audio", f"{rec.key}.npy")
        full = np.ascontiguousarray(sample.audio_full, "<f4")
        write_bytes(audio_file, npy_header(np.float32, full.shape) + full.tobytes(), durable=False)
        identity = Identity(rec.sentence, m.emotion_labels[rec.emotion], rec.intensity)
        seq = SequenceId(rec.subject, rec.sequence, identity)
        where = f"{label}:{rec.key}"
        split = given.get(rec.key, "")
        scan = StagedScan(seq, where, MOTION_CONTAINER if not representation.is_vertices else "array", rec.frames,
                          representation.vertices if representation.is_vertices else 0,
                          os.path.relpath(scan_file, work), split=split,
                          representation=None if representation.is_vertices else representation)
        audio = StagedAudio(seq, where, len(full), os.path.relpath(audio_file, work), split)
        alignment = Alignment(rec.frames, rec.scan_frames, rec.audio_samples_original, rec.mismatch_s, m.fps)
        plan.samples.append(PlannedSample(seq, alignment, scan, audio, emotion=rec.emotion))
    plan.n_sequences = len(plan.samples)
    plan.emotions = list(m.emotion_labels)
    if representation.is_vertices:
        _templates(plan, representation, template, faces)
    for subject in sorted({s.sequence.subject for s in plan.samples}, key=natural_key) if shapes else ():
        try:
            plan.shapes[subject] = shape_coefficients(f"shapes({subject!r})", shapes(subject), representation)
        except InputError as exc:
            raise DatasetError(str(exc)) from None
    assign_shards(plan, opts)
    arrays = template_arrays(plan)
    templates_npz = npz_bytes(arrays)
    records = write_shards(plan, opts, work, out, arrays, plan_hash(plan, opts, templates_npz))
    write_bytes(os.path.join(out, TEMPLATES), templates_npz)
    inputs = [InputFile(label, *digest_file(os.path.join(source.folder, MANIFEST)))]
    doc = build_manifest(TaskPlan([], synthetic=m.synthetic), [StagedTask("derive", inputs=inputs)], plan, records,
                         templates_npz, opts)
    if residual:
        if derivation.residual is not None:
            raise DatasetError("derivation: residual given twice (in the derivation and by the transform)")
        written = {e.key for r in records for e in r.samples}
        derivation = replace(derivation, residual={k: v for k, v in residual.items() if k in written})
    manifest = seal({**doc, "derivation": derivation.to_json()})
    path = os.path.join(out, MANIFEST)
    write_json(path, manifest)
    return replace(manifest_record(manifest, path, check_schema=False), folder=out)


def _residual(key: str, frames: object, t: int) -> tuple[float, ...]:
    """A transform's per-frame residual of sample ``key``: (T,) finite numbers ≥ 0."""
    r = np.asarray(frames, np.float64)
    if r.shape != (t,) or not (np.isfinite(r).all() and (r >= 0).all()):
        raise DatasetError(f"{key}: the transform's residual is {r.shape}, expected ({t},) finite metres ≥ 0")
    return tuple(r.tolist())


def _templates(plan: Plan, representation: Representation, template: Callable[[str], np.ndarray],
               faces: np.ndarray | None) -> None:
    """Each subject's rest mesh (``template(subject)``, (V, 3)) and the shared ``faces``, kept as
    prepare keeps a template under the ``none`` recipe; DatasetError naming the subject for one
    of the wrong shape or not finite."""
    tri = None if faces is None else np.asarray(faces).astype(np.int32)
    v = representation.vertices
    if tri is not None and (tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and not 0 <= tri.min() <= tri.max() < v)):
        raise DatasetError(f"faces {tri.shape}: expected (F, 3) indices below {representation.vertices}")
    for subject in sorted({s.sequence.subject for s in plan.samples}, key=natural_key):
        raw = np.asarray(template(subject), np.float64)
        if raw.shape != (representation.vertices, 3) or not np.isfinite(raw).all():
            raise DatasetError(f"template {subject}: {raw.shape}, expected ({representation.vertices}, 3) finite")
        stats = subject_stats(raw, tri, DERIVED_RECIPE, subject)
        normalised = raw.astype(np.float32)
        fault = template_fault(subject, raw, normalised, stats)
        if fault is not None:
            raise DatasetError(fault)
        plan.templates[subject] = StagedTemplate(subject, f"template {subject}", representation.vertices,
                                                 0 if tri is None else len(tri), "")
        plan.meshes[subject] = TemplateMesh(raw, tri, normalised)
        plan.stats[subject] = stats
        plan.spaces[subject] = None
