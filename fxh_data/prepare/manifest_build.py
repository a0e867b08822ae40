"""The manifest ``prepare`` writes last: every sample's record, every shard, the splits, the
normalisation, the report of every input and its provenance (``build_manifest``; sealed and
read back by ``fxh_data.dataset.manifest``).
"""

from __future__ import annotations

import hashlib
import json

from fxh_data import __version__
from fxh_data.corpora import get_corpus, natural_key
from fxh_data.dataset.records import Ignored, RegionList, RegionsRecord, StagedTask, VertexSubsetRecord, WrittenShard
from fxh_data.dataset.shards import vertex_member
from fxh_data.motion.representation import Representation
from fxh_data.prepare.align import SAMPLE_RATE
from fxh_data.prepare.options import PrepareOptions
from fxh_data.prepare.plan import Plan
from fxh_data.prepare.splits import GIVEN_SPLIT, default_preset, splits_for
from fxh_data.prepare.stage import TaskPlan
from fxh_data.prepare.subset import REGION_ARRAY

TEMPLATES = "templates.npz"
FORMAT = "fxh-dataset"
# 4: the motion's ``representation`` (vertices of a named topology, weights or parameters of named
# channels in ``motion.npy``), a derived dataset's ``derivation``;
# 3: free sequence names, optional sentence and intensity, the emotion an index into ``emotions``;
# 2: audio.npy holds the whole recording, the aligned span recorded
SCHEMA_VERSION = 4


def build_manifest(task_plan: TaskPlan, markers: list[StagedTask], plan: Plan, shard_records: list[WrittenShard],
                   templates_npz: bytes, opts: PrepareOptions) -> dict:
    """The manifest of the dataset (README, "The dataset format"; ``schemas/manifest.schema.json``),
    not yet sealed: what was written (``shard_records``, in shard order; ``templates_npz``, the
    bytes of templates.npz) and the report of every input (``task_plan``, stage 1's ``markers``,
    the ``plan``)."""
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
    stats = {k: plan.stats[k].to_json() for k in subjects}
    if plan.channels:  # no template, no statistics: each subject of the samples, without a mesh
        subjects = {subject: {"template_source": "", "vertices": 0,
                              "samples": sum(1 for e in samples if e.subject == subject), "space": None}
                    for subject in sorted({e.subject for e in samples}, key=natural_key)}
        stats = {}
    representation = plan.representation or Representation.vertices_of(0)
    vertices = (samples[0].members[vertex_member(opts.vertex_dtype)[0]].shape[1]
                if samples and not plan.channels else 0)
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
        "vertices": vertices,
        "vertex_encoding": opts.vertex_dtype,
        "float16_max_error": max(f16) if f16 else None,
        # the dataset's units and axes where its subjects share them (else null: see each subject's)
        "space": json.loads(next(iter(spaces))) if len(spaces) == 1 else None,
        "normalisation": {"recipe": opts.recipe, "subjects": stats},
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
            # a motion of weights or parameters: its file ("motion"), and no template
            "sequences": {k: {"motion": s.scan.source, "audio": s.audio.source} if s.scan.motion else
                          {"scan": s.scan.source, "audio": s.audio.source,
                           "template": plan.templates[s.sequence.subject].source} for k, s in by_key.items()},
        },
        **_selection_json(plan, subjects),
        "representation": representation.to_json(),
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
