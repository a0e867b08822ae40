"""``prepare``: corpus (archives and/or folders) → normalised, audio-aligned, checksummed shards.

The run, top to bottom (``prepare``, then ``_build``), each step in a module of its own:

1. the options checked and the frame rates resolved (``fxh_data.prepare.options``);
2. the output folder claimed and reconciled with what an earlier run left there
   (``fxh_data.prepare.folder``);
3. stage 1 (``fxh_data.prepare.stage``): every input decoded once into ``DIR/.fxh-work``;
4. planning (``fxh_data.prepare.plan``): deterministically, which sequences are written and which
   are skipped (and why), packed in sorted order into shards;
5. stage 2 (``fxh_data.prepare.write``): each shard written (normalising and cropping on the way)
   under a temporary name before it is renamed;
6. ``templates.npz``, then the manifest last (``fxh_data.prepare.manifest_build``).

Both stages leave markers, so an interrupted run resumes where it stopped; the output depends
only on the decoded content, never on the order of the inputs, on archive vs folder, or on
``--jobs``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace

from fxh_data.corpora import get_corpus
from fxh_data.dataset.manifest import MANIFEST, manifest_record, seal
from fxh_data.dataset.records import Manifest, StagedTask
from fxh_data.errors import UsageError
from fxh_data.faults import crash_point
from fxh_data.io.atomic import npz_bytes, write_bytes, write_json
from fxh_data.io.outdir import OutputFolder
from fxh_data.prepare.folder import (
    WORK,
    WORK_FOLDERS,
    check_disjoint,
    clear_dataset,
    is_legacy_dataset,
    is_own_name,
    read_record,
    reconcile,
    remove_stale_shards,
    request_for,
)
from fxh_data.prepare.manifest_build import TEMPLATES, build_manifest
from fxh_data.prepare.options import PrepareOptions, resolve_rates, source_paths
from fxh_data.prepare.plan import Plan, assign_shards, make_plan, plan_hash, template_arrays
from fxh_data.prepare.stage import TaskPlan, marker_path, plan_tasks, run_task
from fxh_data.prepare.subset import VertexSelection, read_selection
from fxh_data.prepare.write import write_shards
from fxh_data.progress import Progress, run_jobs

__all__ = ["PrepareOptions", "PrepareResult", "prepare"]


@dataclass
class PrepareResult:
    """What ``prepare`` did: the dataset's manifest (the record of the ``manifest.json`` written,
    or found up to date), and whether it was already up to date (the same command had finished
    before: nothing was read or rewritten). A manifest without samples is the report of a run that
    could write nothing: it is not kept on disk."""

    manifest: Manifest
    up_to_date: bool = False


def prepare(sources: list[str] | str | os.PathLike, out: str | os.PathLike, opts: PrepareOptions) -> PrepareResult:
    """Prepare the corpus in ``sources`` (archives and/or folders, in any order and mix) into the
    dataset folder ``out``: ``manifest.json``, ``templates.npz`` and ``shard-NNNNNN.tar`` (README,
    "The dataset format"). ``opts``: the corpus layout (``corpus``: 'biwi', 'vocaset',
    'faceformer', 'meshseq'), the normalisation ``recipe``, frame rates, float16 offsets, the
    audio/scan ``tolerance_s`` (seconds), ``shard_bytes``, ``jobs`` (worker processes),
    ``progress`` (bars on stderr).

    Returns a ``PrepareResult``: ``manifest`` (the ``Manifest`` written to ``out/manifest.json``; its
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
    check_disjoint(sources, out)
    selection = read_selection(opts.vertices, opts.regions, opts.regions_indexing)
    task_plan = plan_tasks(sources, corpus)
    declared = corpus.declared_spaces(sources)
    request = request_for(sources, opts, task_plan)
    if selection.digest():  # only where given: the request of a dataset made without them is unchanged
        request["selection"] = selection.digest()
    with OutputFolder(out, "dataset", legacy=is_legacy_dataset) as folder:
        try:
            done = reconcile(folder, request, opts.force)
        except BaseException:
            folder.remove_if_created()
            raise
        if done is not None:
            return PrepareResult(manifest_record(done, os.path.join(out, MANIFEST), check_schema=False),
                                 up_to_date=True)
        folder.write_marker(request)
        folder.clear_partials(is_own_name)
        manifest = _build(task_plan, opts, out, declared, selection)
        if not manifest.samples:  # a failed run: its report is returned, no empty dataset stays behind
            clear_dataset(out)
            os.remove(folder.marker)
            folder.remove_if_created()
    return PrepareResult(manifest)


# prepare's options that only vertices take (option → whether it was given); a channel corpus refuses them
VERTEX_OPTIONS: dict[str, Callable[[PrepareOptions], bool]] = {
    "--vertices": lambda o: o.vertices is not None, "--regions": lambda o: o.regions is not None,
    "--float16": lambda o: o.vertex_dtype != "float32", "--recipe": lambda o: o.recipe not in ("faceXhubert", "none"),
    "--units": lambda o: o.units is not None, "--up": lambda o: o.up is not None,
    "--front": lambda o: o.front is not None}


def _refuse_vertex_options(plan: Plan, opts: PrepareOptions) -> None:
    """UsageError (one line, naming the first sample's file) for an option of ``VERTEX_OPTIONS``
    given for a corpus of weights or parameters, which it would not change."""
    given = [name for name, used in VERTEX_OPTIONS.items() if used(opts)]
    if given:
        verb = "apply" if len(given) > 1 else "applies"
        raise UsageError(f"{plan.samples[0].scan.source}: holds {plan.representation.describe()}, and "
                         f"{', '.join(given)} {verb} to vertices only: prepare it without")


def _build(task_plan: TaskPlan, opts: PrepareOptions, out: str, declared: dict[str, dict[str, str]],
           selection: VertexSelection | None = None) -> Manifest:
    """Stage 1, planning, stage 2, the templates and the manifest, each resuming from what an
    interrupted run left in the work folder; returns the manifest written (sealed), its record read
    from the JSON document written (not from the file; its objects in the order they were built)."""
    work = os.path.join(out, WORK)
    for sub in WORK_FOLDERS:
        os.makedirs(os.path.join(work, sub), exist_ok=True)
    markers = _run_stage1(task_plan, opts, work)
    plan = make_plan(task_plan, markers, opts, work, declared, selection or VertexSelection())
    if plan.channels:  # weights and parameters are stored as read: no normalisation, float32
        _refuse_vertex_options(plan, opts)
        opts = replace(opts, recipe="none", vertex_dtype="float32")
    assign_shards(plan, opts)
    templates = template_arrays(plan)
    templates_npz = npz_bytes(templates)
    shard_records = write_shards(plan, opts, work, out, templates, plan_hash(plan, opts, templates_npz))
    write_bytes(os.path.join(out, TEMPLATES), templates_npz)
    crash_point("templates")
    path = os.path.join(out, MANIFEST)
    manifest = seal(build_manifest(task_plan, markers, plan, shard_records, templates_npz, opts))
    write_json(path, manifest)
    crash_point("manifest")
    remove_stale_shards(out, {r.name for r in shard_records})
    shutil.rmtree(work)
    return manifest_record(manifest, path, check_schema=False)


def _run_stage1(task_plan: TaskPlan, opts: PrepareOptions, work: str) -> list[StagedTask]:
    """Run every stage-1 task without a finished marker (largest first, ``opts.jobs`` at a time);
    returns the markers of all of them, in task order."""
    markers: dict[str, StagedTask] = {}
    todo = []
    for t in task_plan.tasks:
        marker = read_record(marker_path(work, t), StagedTask.from_json)
        if marker is not None and marker.task == t.id:
            markers[t.id] = marker
        else:
            todo.append(t)
    total = sum(t.size for t in todo)
    calls = {t.id: (t, opts.corpus, work) for t in sorted(todo, key=lambda t: -t.size)}  # largest first
    with Progress("read", total, "B", opts.progress, opts.jobs) as bar:
        markers.update(run_jobs(bar, opts.jobs, run_task, calls))
    return [markers[t.id] for t in task_plan.tasks]
