"""Stage 2: the planned samples written into shards, each shard by one job, atomically.

Every sample is normalised (``fxh_data.prepare.normalize``) and cropped on the way, in chunks of
``CHUNK_FRAMES`` frames, and checked against validate's bounds before a byte of it is written.
Each shard leaves a ``WrittenShard`` record in the work folder (``folder.shard_record_path``): a
rerun of the same plan keeps the shards whose record it finds.
"""

from __future__ import annotations

import os

import numpy as np

from fxh_data.dataset.records import Member, PlannedSample, SampleRecord, Skipped, StagedScan, WrittenShard
from fxh_data.dataset.shards import AUDIO, FRAMESTATS, META, SHARD_PATTERN, ShardWriter, vertex_member
from fxh_data.dataset.validate import audio_faults, motion_faults, sample_faults
from fxh_data.faults import crash_point
from fxh_data.io.atomic import write_json
from fxh_data.motion.representation import MOTION, Representation
from fxh_data.prepare.folder import read_record, shard_record_path
from fxh_data.prepare.normalize import SubjectStats, frame_stats, normalise
from fxh_data.prepare.options import PrepareOptions
from fxh_data.prepare.plan import Plan, sample_info
from fxh_data.progress import Progress, run_jobs

CHUNK_FRAMES = 16  # frames normalised (and encoded) at a time


def write_shards(plan: Plan, opts: PrepareOptions, work: str, out: str, templates: dict[str, np.ndarray],
                 plan_hash: str) -> list[WrittenShard]:
    """Write every shard of ``plan`` into ``out`` (``opts.jobs`` at a time) and return their
    records in shard order; a shard whose record of this ``plan_hash`` is in the work folder, and
    whose file is there, is kept as it is. ``templates``: the arrays of templates.npz."""
    n_shards = (plan.samples[-1].shard + 1) if plan.samples else 0
    jobs: list[tuple[int, list[PlannedSample]]] = [(i, [s for s in plan.samples if s.shard == i])
                                                   for i in range(n_shards)]
    records: dict[int, WrittenShard] = {}
    todo = []
    for i, samples in jobs:
        name = SHARD_PATTERN.format(i)
        rec = read_record(shard_record_path(work, name), WrittenShard.from_json)
        if rec is not None and rec.plan == plan_hash and os.path.exists(os.path.join(out, name)):
            records[i] = rec
            continue
        todo.append((i, samples))
    total = sum(s.alignment.frames for _, samples in todo for s in samples)
    calls = {i: (i, samples, [plan.metas[s.key] for s in samples], plan.stats, templates, opts, work, out, plan_hash,
                 plan.keep, plan.representation if plan.channels else None) for i, samples in todo}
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
    """The normalised vertices of a sample's first t frames, in chunks of ``CHUNK_FRAMES``; as
    float16 offsets from ``ref`` where ``vdtype`` is float16 (the largest round-trip error in
    ``max_err[0]``)."""
    for i in range(0, t, CHUNK_FRAMES):
        chunk = raw[i:i + CHUNK_FRAMES]
        pf = None if per_frame is None else per_frame[i:i + CHUNK_FRAMES]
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
    for i, chunk in zip(range(0, t, CHUNK_FRAMES), _vertex_chunks(raw, t, st, per_frame, ref, vdtype, max_err,
                                                                   progress), strict=True):
        out[i:i + len(chunk)] = chunk
    return out


def _motion(s: PlannedSample, work: str, step: int, t: int) -> np.ndarray:
    """The first t kept frames (every ``step``-th) of a staged motion, (t, C) float32 in the
    dataset's channel order (``PlannedSample.columns``)."""
    frames = np.load(os.path.join(work, s.scan.file), mmap_mode="r", allow_pickle=False)[::step][:t]
    return np.ascontiguousarray(frames if s.columns is None else frames[:, list(s.columns)], dtype="<f4")


def _write_motion(writer: ShardWriter, s: PlannedSample, meta: bytes, representation: Representation,
                  opts: PrepareOptions, work: str, shard: str, skipped: list[Skipped], progress) -> SampleRecord | None:
    """A sample of weights or parameters into ``writer``: its ``MOTION``, audio and metadata
    members; None (and the sample in ``skipped``) where validate's bounds refuse its content."""
    t = s.alignment.frames
    motion = _motion(s, work, opts.frame_step, t)
    audio = np.load(os.path.join(work, s.audio.file), mmap_mode="r")
    faults = motion_faults(motion, representation) + audio_faults(audio)
    if progress:
        progress(t)
    if faults:
        f = faults[0]
        skipped.append(Skipped(s.key, s.sequence.subject, s.sequence.seq, f.reason,
                               f"{f.member}: {f.message}; validate would refuse it, not written",
                               s.audio.source if f.member == AUDIO else s.scan.source))
        return None
    members = {MOTION: writer.add_array(f"{s.key}.{MOTION}", np.float32, motion.shape, [motion]),
               AUDIO: writer.add_array(f"{s.key}.{AUDIO}", np.float32, audio.shape, [audio]),
               META: writer.add(f"{s.key}.{META}", len(meta), [meta])}
    return SampleRecord(**sample_info(s).shared(), shard=shard, members=members, first_frame=s.scan.first_frame,
                        source_order=s.source_order)


def write_shard(index: int, samples: list[PlannedSample], metas: list[bytes], stats: dict[str, SubjectStats],
                templates: dict[str, np.ndarray], opts: PrepareOptions, work: str, out: str, plan_hash: str,
                keep: np.ndarray | None = None, representation: Representation | None = None,
                progress=None) -> WrittenShard:
    """Write one shard (atomically) and its resume record; returns the record. ``metas``: each
    sample's metadata member (``plan.sample_json``), ``templates``: the arrays of templates.npz. A sample whose
    content validate would refuse (``fxh_data.dataset.validate.sample_faults``: vertices beyond the
    normalised bound, non-finite or out-of-range audio, …) is not written: the record lists it as
    skipped, with the first fault as its reason. ``keep``: the vertices kept of every frame (sorted
    indices; None: all). ``representation``: the dataset's, where its samples are motions of
    weights or parameters (the ``MOTION`` member, (T, C) float32; None for vertices)."""
    name = SHARD_PATTERN.format(index)
    writer = ShardWriter(os.path.join(out, name))
    vname, vdtype = vertex_member(opts.vertex_dtype)
    entries = []
    skipped = []
    max_err = [0.0]
    try:
        for s, meta in zip(samples, metas, strict=True):
            if representation is not None:
                entry = _write_motion(writer, s, meta, representation, opts, work, name, skipped, progress)
                if entry is not None:
                    entries.append(entry)
                continue
            st = stats[s.sequence.subject]
            t = s.alignment.frames
            raw = _raw_frames(s.scan, work, opts.frame_step, t, keep)
            faces = templates.get(f"{s.sequence.subject}.faces", templates["faces"])
            members: dict[str, Member] = {}
            per_frame = None
            if opts.recipe == "codetalker":
                per_frame = np.concatenate([frame_stats(raw[i:i + CHUNK_FRAMES], faces, st.rotation)
                                            for i in range(0, t, CHUNK_FRAMES)])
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
                                       s.audio.source if f.member == AUDIO else s.scan.source))
                continue
            max_err[0] = max(max_err[0], sample_err[0])
            members[vname] = writer.add_array(f"{s.key}.{vname}", vdtype, vertices.shape, [vertices])
            members[AUDIO] = writer.add_array(f"{s.key}.{AUDIO}", np.float32, audio.shape, [audio])
            if per_frame is not None:
                members[FRAMESTATS] = writer.add_array(f"{s.key}.{FRAMESTATS}", np.float64, per_frame.shape,
                                                       [per_frame])
            members[META] = writer.add(f"{s.key}.{META}", len(meta), [meta])
            entries.append(SampleRecord(**sample_info(s).shared(), shard=name, members=members,
                                        first_frame=s.scan.first_frame))
        sha, size = writer.close()
    except BaseException:
        writer.abort()
        raise
    record = WrittenShard(name, sha, size, tuple(entries), plan_hash,
                          max_err[0] if vdtype == np.float16 else None, tuple(skipped))
    write_json(shard_record_path(work, name), record.to_json())
    crash_point("shard")
    for s in samples:  # staged copies are no longer needed once their shard is final
        for f in [s.audio.file] + ([s.scan.file] if s.scan.staged_copy else []):
            if os.path.exists(os.path.join(work, f)):
                os.remove(os.path.join(work, f))
    return record
