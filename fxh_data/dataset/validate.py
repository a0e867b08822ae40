"""``validate``: prove a prepared dataset is complete and uncorrupted.

Every check reports errors as one-line strings (never ``assert``, which ``python -O`` removes):
the schema; the templates file; each shard's size and sha256 and every member's sha256, read in
one sequential pass; the tar structure against the index; array headers, dtypes and shapes;
finite values; vertex count = template; audio samples = floor(frames × 16000 / fps); split membership against
the presets recomputed from the samples; counts; normalised range sanity. Unknown shard files
in the folder are errors too.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from fxh_data.corpora import corpora
from fxh_data.dataset.manifest import (
    CHECKSUM_FIELD,
    MANIFEST,
    manifest_checksum,
    manifest_record,
    read_json,
    schema_errors,
)
from fxh_data.dataset.records import Manifest, SampleMeta, SampleRecord, ShardEntry
from fxh_data.dataset.shards import (
    AUDIO,
    FRAMESTATS,
    META,
    OFFSETS,
    SHARD_NAME,
    read_npy_header,
    read_tar_index,
    vertex_member,
)
from fxh_data.errors import DatasetError, InputError
from fxh_data.faults import crash_point
from fxh_data.motion.representation import MOTION, Representation
from fxh_data.prepare.align import SAMPLE_RATE, samples_for
from fxh_data.prepare.normalize import SubjectStats, denormalise, subject_stats
from fxh_data.prepare.splits import BUILT_IN, GIVEN_SPLIT, make_splits, splits_for

# Normalised vertices are O(1) under every recipe (the template spans about ±0.5); anything
# beyond this bound means wrong stats or garbage, not a face.
NORMALISED_BOUND = 10.0
AUDIO_BOUND = 4.0  # 16 kHz audio is full-scale [-1, 1]; resampling may overshoot a little
# The statistics are float64 results of one computation, recomputed here (so equal up to the
# order of summation); the normalised template is their float32 rounding. Anything further off
# than these fractions of the template's size is not a rounding.
STATS_TOLERANCE = 1e-9
TEMPLATE_TOLERANCE = 1e-5
_READ = 8 << 20


@dataclass(frozen=True)
class Fault:
    """What a sample's content breaks: the shard ``member`` at fault (``vertices.npy``, ``audio.npy``,
    …), the ``reason`` code a prepare skip carries (``non_finite``, ``out_of_range``) and the
    ``message`` (one line, without the file's name)."""

    member: str
    reason: str
    message: str


def vertex_faults(member: str, verts: np.ndarray, template: np.ndarray | None = None) -> list[Fault]:
    """The bounds of a sample's vertices as stored: (T, V, 3) float32 normalised vertices, or
    float16 offsets from the subject's (V, 3) float32 normalised ``template`` (``member`` OFFSETS),
    decoded in float32 as every reader does. Finite, and within ±NORMALISED_BOUND times the
    template's largest |value| where that is above 1 (the ``none`` recipe's raw units)."""
    decoded = verts.astype(np.float32) + (template if member == OFFSETS and template is not None else 0)
    if not np.isfinite(decoded).all():
        return [Fault(member, "non_finite", "non-finite values")]
    finite = template is not None and np.isfinite(template).all()
    reach = max(1.0, float(np.abs(template).max())) if finite else 1.0
    largest = float(np.abs(decoded).max())
    if largest > NORMALISED_BOUND * reach:
        return [Fault(member, "out_of_range", f"|value| up to {largest:.3g}, beyond the normalised bound "
                      f"{NORMALISED_BOUND * reach}")]
    return []


def audio_faults(audio: np.ndarray) -> list[Fault]:
    """The bounds of a sample's (N,) float32 16 kHz audio: finite, within ±AUDIO_BOUND."""
    if not np.isfinite(audio).all():
        return [Fault(AUDIO, "non_finite", "non-finite samples")]
    largest = float(np.abs(audio).max()) if len(audio) else 0.0
    if largest > AUDIO_BOUND:
        return [Fault(AUDIO, "out_of_range", f"|sample| up to {largest:.3g}, beyond the audio bound {AUDIO_BOUND} "
                      "(full scale is 1)")]
    return []


def motion_faults(motion: np.ndarray, representation: Representation) -> list[Fault]:
    """The bounds of a sample's (T, C) float32 motion of weights or parameters: finite, and
    within the ``representation``'s declared range where it declares one (compared in float32,
    as stored: the first value outside names its channel and 0-based frame)."""
    bad = np.argwhere(~np.isfinite(motion))
    if len(bad):
        t, c = (int(i) for i in bad[0])
        return [Fault(MOTION, "non_finite", f"channel {representation.channels[c]!r}, frame {t}: non-finite value")]
    if representation.range is not None:
        low, high = (np.float32(b) for b in representation.range)
        bad = np.argwhere((motion < low) | (motion > high))
        if len(bad):
            t, c = (int(i) for i in bad[0])
            return [Fault(MOTION, "out_of_range", f"channel {representation.channels[c]!r}, frame {t}: weight "
                          f"{motion[t, c].item()!r} is outside the declared range [{low:g}, {high:g}]")]
    return []


def framestats_faults(framestats: np.ndarray) -> list[Fault]:
    """The codetalker recipe's (T, 4) per-frame statistics (mean xyz, √area): finite."""
    if not np.isfinite(framestats).all():
        return [Fault(FRAMESTATS, "non_finite", "non-finite values")]
    return []


def sample_faults(member: str, verts: np.ndarray, template: np.ndarray | None, audio: np.ndarray,
                  framestats: np.ndarray | None) -> list[Fault]:
    """Every bound ``validate`` holds a sample's content to (``vertex_faults``, ``audio_faults``,
    ``framestats_faults``): what ``prepare`` checks before it writes a sample."""
    return (vertex_faults(member, verts, template) + audio_faults(audio)
            + ([] if framestats is None else framestats_faults(framestats)))


def template_fault(subject: str, raw: np.ndarray, normalised: np.ndarray, stats: SubjectStats) -> str | None:
    """Whether the (V, 3) float32 ``normalised`` template maps back onto the (V, 3) ``raw`` one
    under ``stats`` within TEMPLATE_TOLERANCE of the template's size: None, or why not (a
    normalised template beyond float32, a surface too small for its extent)."""
    with np.errstate(over="ignore", invalid="ignore"):
        err = float(np.abs(denormalise(normalised, stats) - raw).max())
    if not err <= TEMPLATE_TOLERANCE * float(stats.scale.max()):
        return (f"normalised template {subject} does not map back to its raw template "
                f"(off by up to {err:.3g} raw units)")
    return None


@dataclass
class Report:
    folder: str
    errors: list[str] = field(default_factory=list)
    checked: dict = field(default_factory=lambda: {"shards": 0, "samples": 0, "bytes": 0})
    # the manifest as read (load_manifest's, for PreparedDataset), once it parsed into its records
    manifest: Manifest | None = None

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_json(self) -> dict:
        return {"dataset": self.folder, "ok": self.ok, "errors": self.errors, "checked": self.checked}


def validate(folder: str, jobs: int = 1, progress=None, checksums: bool = True, values: bool | None = None,
             manifest: Manifest | None = None) -> Report:
    """Check the prepared dataset in ``folder``: damage is reported, not raised. Returns a
    ``Report``: ``ok`` (True only when everything passes), ``errors`` (one line each, naming the
    file and the fault), ``checked`` (``shards``, ``samples``, ``bytes`` read). ``jobs``: shards
    checked at once (threads); ``progress``: called with byte counts as they are read.
    ``checksums=False`` is the cheap structural part (schema, the manifest's own checksum,
    templates and statistics, file sizes, counts and splits, the tar index and the array headers)
    without hashing or reading the shards' data. ``values`` (default: as ``checksums``) adds, without
    hashing, each sample's contents: finite and within the bounds, the metadata member as the
    index says (what ``fxh-train`` demands with ``checksums=False``). ``manifest``: the folder's
    manifest as a ``PreparedDataset`` opened it (read and checked against the schema): neither read
    nor checked against the schema again."""
    rep = Report(folder)
    path = os.path.join(folder, MANIFEST)
    checked = manifest is not None
    try:
        # bounded in size and depth before it is parsed
        doc, opened = (manifest.to_json(), manifest.file_id) if checked else read_json(path)
    except FileNotFoundError:
        rep.errors.append(f"{path}: missing")
        return rep
    except DatasetError as exc:  # too large, too deep, not JSON, not a regular file
        rep.errors.append(str(exc))
        return rep
    errs = [] if checked else schema_errors(doc)
    if errs:
        rep.errors.extend(f"{MANIFEST}: schema: {e}" for e in errs)
        return rep
    if manifest_checksum(doc) != doc[CHECKSUM_FIELD]:
        rep.errors.append(f"{MANIFEST}: content differs from its manifest_sha256 (edited or corrupted)")
    try:  # the schema admits what the records do not (an integer written 3.0)
        manifest = manifest if checked else replace(manifest_record(doc, MANIFEST, check_schema=False),
                                                    folder=folder, file_id=opened)
    except DatasetError as exc:
        rep.errors.append(str(exc))
        return rep
    rep.manifest = manifest
    samples, listed = list(manifest.samples), list(manifest.shards)
    templates = _check_templates(folder, manifest, rep)
    _check_files(folder, listed, rep)
    _check_counts_and_splits(manifest, samples, listed, rep)
    _check_representation(manifest, rep)
    by_shard: dict[str, list[SampleRecord]] = {}
    for s in samples:
        by_shard.setdefault(s.shard, []).append(s)
    shards = [sh for sh in listed if os.path.isfile(os.path.join(folder, sh.name))]

    def check(sh: ShardEntry) -> tuple[list[str], int]:
        return _check_shard(folder, sh, by_shard.get(sh.name, []), manifest, templates, progress, checksums,
                            checksums if values is None else values)

    if jobs <= 1:
        results = [check(sh) for sh in shards]
    else:
        pool = ThreadPoolExecutor(jobs)
        try:
            results = list(pool.map(check, shards))
        finally:  # on Ctrl-C or SIGTERM no further shard is started (those running end within seconds)
            pool.shutdown(wait=False, cancel_futures=True)
    for errors, nbytes in results:
        rep.errors.extend(errors)
        rep.checked["bytes"] += nbytes
    rep.checked["shards"] = len(shards)
    rep.checked["samples"] = sum(len(by_shard.get(sh.name, [])) for sh in shards)
    return rep


def _sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_READ):
            h.update(chunk)
    return h.hexdigest()


def _check_templates(folder: str, m: Manifest, rep: Report) -> dict:
    name = m.templates.file
    path = os.path.join(folder, name)
    if not os.path.isfile(path):
        rep.errors.append(f"{name}: missing")
        return {}
    if os.path.getsize(path) != m.templates.size or _sha256_file(path) != m.templates.sha256:
        rep.errors.append(f"{name}: size or sha256 differs from the manifest (file changed or corrupted)")
        return {}
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile/numpy raise several types
        rep.errors.append(f"{name}: unreadable ({exc})")
        return {}
    if not m.motion.is_vertices:  # weights or parameters: no template mesh (templates.npz: faces (0, 3))
        return arrays
    for subject in m.subjects:
        t = arrays.get(f"{subject}.normalised")
        if t is None or t.shape != (m.vertices, 3):
            rep.errors.append(f"{name}: template {subject} missing or not ({m.vertices}, 3)")
            continue
        rep.errors.extend(_check_stats(m, name, subject, arrays))
    return arrays


def _check_stats(m: Manifest, name: str, subject: str, arrays: dict) -> list[str]:
    """The manifest's statistics must be those of the raw template (recomputed here), and must map
    the normalised template back onto the raw one: a manifest resealed with other statistics
    fails, and ``to_raw`` can be trusted."""
    raw = arrays.get(f"{subject}.raw")
    if raw is None or raw.shape != (m.vertices, 3):
        return [f"{name}: raw template {subject} missing or not ({m.vertices}, 3)"]
    try:
        stored = SubjectStats.from_json(m.normalisation.subjects[subject])
    except (KeyError, ValueError, TypeError):
        return [f"{MANIFEST}: no usable normalisation statistics for {subject}"]
    faces = arrays.get(f"{subject}.faces", arrays.get("faces"))
    try:
        expected = subject_stats(raw, faces, m.normalisation.recipe, subject, stored.rotation)
    except (InputError, ValueError) as exc:
        return [f"{name}: template {subject}: {exc}"]
    if stored.mean.shape != (3,) or stored.scale.shape != (3,) or stored.recipe != expected.recipe \
            or not (np.allclose(stored.mean, expected.mean, rtol=0, atol=STATS_TOLERANCE * expected.scale.max())
                    and np.allclose(stored.scale, expected.scale, rtol=STATS_TOLERANCE, atol=0)):
        return [f"{MANIFEST}: normalisation statistics of {subject} are not those of its raw template "
                f"(mean {stored.mean.tolist()} vs {expected.mean.tolist()}, scale {stored.scale.tolist()} vs "
                f"{expected.scale.tolist()})"]
    fault = template_fault(subject, raw, arrays[f"{subject}.normalised"], stored)
    return [] if fault is None else [f"{name}: {fault}"]


def _check_files(folder: str, shards: list[ShardEntry], rep: Report) -> None:
    listed = {sh.name: sh for sh in shards}
    names = os.listdir(folder)
    present = {n for n in names if SHARD_NAME.match(n)}
    # any shard-*.tar, not only fxh's own names: a webdataset glob over the folder would read it
    for name in sorted(n for n in names if fnmatch.fnmatch(n, "shard-*.tar") and n not in listed):
        rep.errors.append(f"{name}: shard file not in the manifest (unknown shard)")
    for name in sorted(set(listed) - present):
        rep.errors.append(f"{name}: missing")
    for name in sorted(present & set(listed)):
        size = os.path.getsize(os.path.join(folder, name))
        if size != listed[name].size:
            rep.errors.append(f"{name}: {size} bytes, manifest says {listed[name].size} (truncated or extended)")


def _check_representation(m: Manifest, rep: Report) -> None:
    """The representation against the manifest's other fields: vertices of its vertex count; for
    weights and parameters no vertices, no normalisation, and every reordered sample's
    ``source_order`` an order of the C channels."""
    r = m.motion
    if r.is_vertices:
        if r.vertices != m.vertices:
            rep.errors.append(f"{MANIFEST}: representation has {r.vertices} vertices, the manifest {m.vertices}")
        return
    if m.vertices != 0 or m.normalisation.recipe != "none" or m.vertex_encoding != "float32":
        rep.errors.append(f"{MANIFEST}: a {r.kind} dataset has vertices 0, recipe none and float32 (it says "
                          f"{m.vertices}, {m.normalisation.recipe}, {m.vertex_encoding})")
    for s in m.samples:
        if s.source_order is not None and len(s.source_order) != r.width:
            rep.errors.append(f"{MANIFEST}: sample {s.key}: source_order of {len(s.source_order)} columns, the "
                              f"representation has {r.width} channels")


def _check_counts_and_splits(m: Manifest, samples: list[SampleRecord], shards: list[ShardEntry], rep: Report) -> None:
    keys = [s.key for s in samples]
    if len(set(keys)) != len(keys):
        rep.errors.append(f"{MANIFEST}: duplicate sample keys")
    c = m.counts
    if c.written != len(samples) or c.skipped != len(m.skipped):
        rep.errors.append(f"{MANIFEST}: counts do not match the sample and skipped lists")
    if c.input_sequences != c.written + c.skipped:
        rep.errors.append(f"{MANIFEST}: {c.input_sequences} input sequences but {c.written} written "
                          f"+ {c.skipped} skipped")
    shard_names = {sh.name for sh in shards}
    per_shard: dict[str, int] = {}
    for s in samples:
        per_shard[s.shard] = per_shard.get(s.shard, 0) + 1
        if s.shard not in shard_names:
            rep.errors.append(f"{MANIFEST}: sample {s.key} points to unlisted shard {s.shard}")
        if s.audio_samples != samples_for(s.frames, m.fps):
            rep.errors.append(f"{s.key}: {s.audio_samples} audio samples for {s.frames} frames "
                              f"(expected {samples_for(s.frames, m.fps)} at {m.fps} fps)")
        if m.schema_version >= 2 and (s.audio_aligned != (0, s.audio_samples)
                                         or s.audio_samples_original < s.audio_samples):
            span = None if s.audio_aligned is None else list(s.audio_aligned)
            rep.errors.append(f"{s.key}: aligned audio span {span} is not the first "
                              f"{s.audio_samples} of its {s.audio_samples_original} samples")
        if s.subject not in m.subjects:
            rep.errors.append(f"{s.key}: subject {s.subject} has no template in the manifest")
        if s.emotion >= len(m.emotion_labels):
            rep.errors.append(f"{s.key}: emotion {s.emotion} is not an index into the {len(m.emotion_labels)} "
                              "emotions of the manifest")
    if m.schema_version >= 3:
        carried = sorted({s.intensity for s in samples if s.intensity is not None})
        if list(m.emotion_intensities) != carried:
            rep.errors.append(f"{MANIFEST}: intensities {list(m.emotion_intensities)}, but the samples carry {carried}")
    for sh in shards:
        if per_shard.get(sh.name, 0) != sh.samples:
            rep.errors.append(f"{sh.name}: manifest lists {sh.samples} samples, the index {per_shard.get(sh.name, 0)}")
    triples = [(s.key, s.subject, s.sentence) for s in samples]
    if m.samples_per_frame != SAMPLE_RATE / m.fps:
        rep.errors.append(f"{MANIFEST}: samples_per_frame {m.samples_per_frame} is not 16000 / {m.fps} fps")
    corpus = corpora().get(m.corpus)  # a third-party corpus not installed here: its presets as listed
    ruled = {p: s for p, s in m.splits.items() if p != GIVEN_SPLIT}
    named = {**BUILT_IN, **{p.name: p for p in corpus.split_presets}} if corpus is not None else BUILT_IN
    presets = corpus.split_presets if corpus is not None else tuple(named[p] for p in ruled if p in named)
    if set(ruled) != set(splits_for(triples, presets)):
        rep.errors.append(f"{MANIFEST}: split presets {sorted(ruled)}, expected "
                          f"{sorted(splits_for(triples, presets))} for these samples")
    given = [k for split in m.splits.get(GIVEN_SPLIT, {}).values() for k in split]
    if len(set(given)) != len(given) or not set(given) <= set(keys):
        rep.errors.append(f"{MANIFEST}: the {GIVEN_SPLIT} splits name a sample twice or one that is not in the dataset")
    if m.default_split is not None and m.default_split not in m.splits:
        rep.errors.append(f"{MANIFEST}: default split {m.default_split} is not defined")
    for preset, splits in ruled.items():
        if preset not in named:
            rep.errors.append(f"{MANIFEST}: unknown split preset {preset}")
            continue
        if splits != make_splits(named[preset], triples):
            rep.errors.append(f"{MANIFEST}: split preset {preset} does not match its rule for these samples")


def _npy_info(header: bytes) -> tuple[np.dtype, tuple, int]:
    """dtype, shape and data offset of a shard member's header: fxh writes version 1.0, C order."""
    version, dtype, shape, fortran, offset = read_npy_header(header)
    if version != (1, 0):
        raise ValueError(f"npy version {version}")
    if fortran:
        raise ValueError("Fortran-ordered array")
    return dtype, shape, offset


def _check_checksums(path: str, name: str, shard: ShardEntry, samples: list[SampleRecord], ranges: list,
                     progress) -> list[str]:
    """One sequential pass: the shard's sha256 and every member's."""
    errors = []
    member_hash = {(k, suf): hashlib.sha256() for _, _, k, suf in ranges}
    whole = hashlib.sha256()
    with open(path, "rb") as f:
        pos = 0
        i = 0
        while chunk := f.read(_READ):
            whole.update(chunk)
            end_chunk = pos + len(chunk)
            j = i
            while j < len(ranges) and ranges[j][0] < end_chunk:
                a, b, k, suf = ranges[j]
                lo, hi = max(a, pos), min(b, end_chunk)
                if hi > lo:
                    member_hash[(k, suf)].update(chunk[lo - pos:hi - pos])
                if b <= end_chunk:
                    if j == i:
                        i += 1
                j += 1
            pos = end_chunk
            if progress:
                progress(len(chunk))
    if whole.hexdigest() != shard.sha256:
        errors.append(f"{name}: sha256 differs from the manifest (file changed or corrupted)")
    for s in samples:
        for suffix, mem in s.members.items():
            if member_hash[(s.key, suffix)].hexdigest() != mem.sha256:
                errors.append(f"{name}: {s.key}.{suffix}: sha256 differs from the manifest")
    return errors


def _check_shard(folder: str, shard: ShardEntry, samples: list[SampleRecord], m: Manifest, templates: dict, progress,
                 checksums: bool = True, values: bool = True) -> tuple[list[str], int]:
    name = shard.name
    path = os.path.join(folder, name)
    errors: list[str] = []
    size = os.path.getsize(path)
    ranges = sorted((mem.offset, mem.offset + mem.size, s.key, suffix)
                    for s in samples for suffix, mem in s.members.items())
    for start, end, key, suffix in ranges:
        if end > size:
            errors.append(f"{name}: {key}.{suffix} lies outside the shard (bytes {start}–{end} of {size})")
    if checksums:
        errors.extend(_check_checksums(path, name, shard, samples, ranges, progress))
    crash_point("check")
    # 2. The tar structure must be exactly the index.
    try:
        tar = {n: (off, sz) for n, off, sz in read_tar_index(path)}
    except Exception as exc:  # tarfile raises ReadError, EOFError, ...
        errors.append(f"{name}: not a readable tar ({exc})")
        return errors, size
    expected = {f"{s.key}.{suffix}" for s in samples for suffix in s.members}
    for extra in sorted(set(tar) - expected):
        errors.append(f"{name}: member {extra} is not in the manifest")
    for s in samples:
        for suffix, mem in s.members.items():
            got = tar.get(f"{s.key}.{suffix}")
            if got is None:
                errors.append(f"{name}: member {s.key}.{suffix} missing from the tar")
            elif got != (mem.offset, mem.size):
                errors.append(f"{name}: {s.key}.{suffix} at {got} in the tar, manifest says ({mem.offset}, {mem.size})")
    if errors:
        return errors, size
    # 3. Arrays: headers, shapes, dtypes, values.
    mm = np.memmap(path, dtype=np.uint8, mode="r")
    for s in samples:
        errors.extend(_check_sample(mm, name, s, m, templates, values=values))
    return errors, size


def _check_sample(mm: np.memmap, shard: str, s: SampleRecord, m: Manifest, templates: dict,
                  values: bool = True) -> list[str]:
    """Headers, dtypes and shapes of a sample's arrays against the index; with ``values``, their
    contents too (finite, in range) and the metadata member."""
    key, t = s.key, s.frames
    errors: list[str] = []
    arrays: dict[str, np.ndarray] = {}
    for suffix, mem in s.members.items():
        if suffix == META:
            continue
        try:
            dtype, shape, hlen = _npy_info(bytes(mm[mem.offset:mem.offset + min(mem.size, 4096)]))
        except ValueError as exc:
            errors.append(f"{shard}: {key}.{suffix}: bad .npy header ({exc})")
            continue
        if mem.offset + hlen != mem.data_offset or shape != mem.shape or dtype.str != mem.dtype:
            errors.append(f"{shard}: {key}.{suffix}: header ({dtype.str}, {shape}) does not match the index")
            continue
        if hlen + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize != mem.size:
            errors.append(f"{shard}: {key}.{suffix}: size does not match its shape")
            continue
        start = mem.data_offset
        arrays[suffix] = mm[start:start + mem.size - hlen].view(dtype).reshape(shape)
    if m.motion.is_vertices:
        errors.extend(_check_vertices(shard, s, arrays, m, templates, values, errors))
    else:
        errors.extend(_check_motion(shard, key, arrays.get(MOTION), t, m.motion, values, errors))
    audio = arrays.get(AUDIO)
    if audio is not None:  # schema 2 keeps the whole recording, schema 1 the aligned span only
        n = s.audio_samples_original if m.schema_version >= 2 else samples_for(t, m.fps)
        if audio.shape != (n,) or audio.dtype.str != "<f4":
            errors.append(f"{shard}: {key}.{AUDIO}: {audio.dtype.str} {audio.shape}, expected <f4 ({n},)")
        elif values:
            errors.extend(f"{shard}: {key}.{f.member}: {f.message}" for f in audio_faults(audio))
    if m.normalisation.recipe == "codetalker":
        fs = arrays.get(FRAMESTATS)
        if fs is None or fs.shape != (t, 4):
            errors.append(f"{shard}: {key}: {FRAMESTATS} missing or misshapen")
        elif values:
            errors.extend(f"{shard}: {key}.{f.member}: {f.message}" for f in framestats_faults(fs))
    if not values:
        return errors
    meta_mem = s.members[META]
    try:
        meta = SampleMeta.from_json(json.loads(bytes(mm[meta_mem.offset:meta_mem.offset + meta_mem.size])),
                                    f"{shard}: {key}.{META}")
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        return errors + [f"{shard}: {key}.{META}: not valid JSON ({exc})"]
    except DatasetError as exc:
        return errors + [str(exc)]
    channels = None if m.motion.is_vertices else m.motion
    expected = SampleMeta(**s.shared(), fps=m.fps, sample_rate=SAMPLE_RATE, recipe=m.normalisation.recipe,
                          vertex_encoding=m.vertex_encoding, representation=channels)
    for name in SampleMeta.__dataclass_fields__:
        got, want = getattr(meta, name), getattr(expected, name)
        if name == "representation" and got != want:
            errors.append(f"{shard}: {key}.{META}: {_representation_difference(got, want)}")
        elif got != want:
            errors.append(f"{shard}: {key}.{META}: {name} = {got!r}, manifest says {want!r}")
    return errors


def _representation_difference(got: Representation | None, want: Representation | None) -> str:
    """How a metadata member's representation differs from the manifest's, in one line: the first
    channel whose name or place differs, else both descriptions."""
    if got is not None and want is not None and got.channels is not None and want.channels is not None:
        for i, (a, b) in enumerate(zip(got.channels, want.channels, strict=False)):
            if a != b:
                return (f"channel {i} is {a!r}, the manifest's channel {i} is {b!r} (its channel names or their "
                        "order differ from the manifest's)")
        if len(got.channels) != len(want.channels):
            return f"{len(got.channels)} channels, the manifest's representation has {len(want.channels)}"
    shown = [r.describe() if r is not None else "none" for r in (got, want)]
    return f"representation {shown[0]}, the manifest's is {shown[1]}"


def _check_vertices(shard: str, s: SampleRecord, arrays: dict[str, np.ndarray], m: Manifest, templates: dict,
                    values: bool, found: list[str]) -> list[str]:
    """A sample's vertex member: (T, V, 3) of the vertex encoding's dtype, V the template's; with
    ``values``, within the normalised bounds (``vertex_faults``)."""
    key, t, v = s.key, s.frames, m.vertices
    vname, want = vertex_member(m.vertex_encoding)
    verts = arrays.get(vname)
    if verts is None:
        return [] if found else [f"{shard}: {key}: no {vname} member"]
    if verts.shape != (t, v, 3) or verts.dtype.str != want.str:
        return [f"{shard}: {key}.{vname}: {verts.dtype.str} {verts.shape}, expected {want.str} ({t}, {v}, 3)"]
    template = templates.get(f"{s.subject}.normalised")
    if template is not None and template.shape[0] != v:
        return [f"{shard}: {key}: {v} vertices, template {s.subject} has {template.shape[0]}"]
    return [f"{shard}: {key}.{f.member}: {f.message}" for f in vertex_faults(vname, verts, template)] if values else []


def _check_motion(shard: str, key: str, motion: np.ndarray | None, t: int, r: Representation, values: bool,
                  found: list[str]) -> list[str]:
    """A sample's ``MOTION`` member: (T, C) <f4 with C the representation's channels; with
    ``values``, within its bounds (``motion_faults``)."""
    if motion is None:
        return [] if found else [f"{shard}: {key}: no {MOTION} member"]
    if motion.shape != (t, r.width) or motion.dtype.str != "<f4":
        return [f"{shard}: {key}.{MOTION}: {motion.dtype.str} {motion.shape}, expected <f4 ({t}, {r.width})"]
    return [f"{shard}: {key}.{f.member}: {f.message}" for f in motion_faults(motion, r)] if values else []
