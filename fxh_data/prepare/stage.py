"""Stage 1 of prepare: read every input once and decode it into a work folder.

The inputs are cut into tasks (one per archive, per sequence file, per folder of loose frames,
and batches of small files). A task streams its input, decodes scans to raw (T, V, 3) float32,
audio to 16 kHz mono float32 and templates to float64 ``.npz``, and ends by writing a JSON
marker listing what it staged and every problem it met. A marker means the task is finished:
a rerun after an interruption skips it. Files appear under their final names only when complete.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    FRAME,
    LISTING,
    OWN,
    SEQUENCE,
    SUBJECT_RULE,
    TEMPLATE,
    TEMPLATES,
    TOPOLOGY,
    Corpus,
    Entry,
    Unknown,
    get_corpus,
    valid_subject_name,
)
from fxh_data.corpora.numbering import frame_run
from fxh_data.dataset.records import (
    MOTION_CONTAINER,
    ROWS,
    Ignored,
    InputFile,
    StagedAudio,
    StagedProblem,
    StagedScan,
    StagedTask,
    StagedTemplate,
)
from fxh_data.dataset.shards import npy_header
from fxh_data.errors import DatasetError, InputError
from fxh_data.faults import crash_point
from fxh_data.io.archive import (
    ArchiveReader,
    Problem,
    digest_file,
    file_kind,
    is_archive,
    iter_tar_bytes,
    read_file_hashed,
    walk_folder,
)
from fxh_data.io.atomic import npz_bytes, replacing, write_bytes, write_json
from fxh_data.io.audio import open_array, open_audio
from fxh_data.io.mesh import read_mesh
from fxh_data.io.names import safe_text
from fxh_data.io.npz import npy_view
from fxh_data.io.safe_pickle import load_restricted
from fxh_data.motion.channels import ChannelSet, order_into
from fxh_data.motion.representation import Representation

SYNTHETIC_MARKER = "fxh-synthetic.json"
_SMALL_BATCH = 64
_IGNORED_EXAMPLES = 5


@dataclass
class Task:
    """kind: 'archive' (one outer archive), 'sequence' (one per-sequence archive file),
    'frames' (one folder of loose frames), 'files' (templates and audio files), 'listing' (one
    part of a corpus' listing files, staged by the corpus: ``Corpus.stage_listing``), 'digest'
    (checksums of inputs too large to read whole)."""

    kind: str
    paths: list[str]
    labels: list[str]  # as messages and the manifest name them (escaped: fxh_data.io.names)
    size: int
    part: str = ""  # 'listing': the part's name
    roles: list[str] = field(default_factory=list)  # 'listing': the role of each of the listing's paths
    names: list[str] = field(default_factory=list)  # 'frames', 'files': paths below the source, as classified
    id: str = ""

    def __post_init__(self) -> None:
        # absolute: the same input spelt another way ('./c', 'c/') is the same task
        stamp = [(os.path.abspath(p), os.stat(p).st_size, os.stat(p).st_mtime_ns) for p in self.paths]
        self.id = hashlib.sha256(json.dumps([self.kind, self.labels, self.part, stamp]).encode()).hexdigest()[:20]

    def listing(self) -> dict[str, tuple[str, str]]:
        """'listing': {role: (path, label)} of the listing's files."""
        return {role: (self.paths[i], self.labels[i]) for i, role in enumerate(self.roles)}


@dataclass
class TaskPlan:
    tasks: list[Task]
    problems: list[Problem] = field(default_factory=list)
    ignored: dict[str, Ignored] = field(default_factory=dict)  # by source folder
    synthetic: bool = False


def source_labels(sources: list[str]) -> dict[str, str]:
    """A label for each source: the shortest tail of its absolute path that no other source
    shares ('faces01.tgz', or 'a/faces01.tgz' beside 'b/faces01.tgz'), whatever their order.
    Labels name the inputs in every message and in the manifest."""
    parts = {s: os.path.abspath(s).strip(os.sep).split(os.sep) for s in sources}
    labels = {}
    for src, p in parts.items():
        for n in range(1, len(p) + 1):
            tail = p[-n:]
            if all(q[-n:] != tail for other, q in parts.items() if other != src):
                break
        labels[src] = safe_text("/".join(tail))
    return labels


def plan_tasks(sources: list[str], corpus: Corpus) -> TaskPlan:
    """Cut the given archives and folders into tasks. Raises InputError for a source that is
    neither an archive nor a folder; a source given twice (the same file) is read once."""
    plan = TaskPlan([])
    unique: dict[str, str] = {}
    for src in sources:
        real = os.path.realpath(src)
        if real in unique:
            plan.problems.append(Problem(safe_text(src), f"given twice (also as {safe_text(unique[real])}); read once",
                                         "duplicate"))
        else:
            unique[real] = src
    labels = source_labels(list(unique.values()))
    for src in unique.values():
        label_root = labels[src]
        if os.path.isdir(src):
            _plan_folder(src, label_root, corpus, plan)
            continue
        kind = file_kind(src)
        entry = corpus.classify(os.path.basename(src)) if kind is None else None
        if isinstance(entry, Entry) and entry.kind == LISTING:
            _plan_listing(corpus, {entry.role: (src, label_root)}, plan)
            # a listing given by itself: fxh-data synth's marker beside it labels its corpus as in a folder
            plan.synthetic |= os.path.isfile(os.path.join(os.path.dirname(src), SYNTHETIC_MARKER))
            continue
        if kind is not None:
            raise InputError(safe_text(src), kind if kind == "no such file or folder" else f"{kind}, not read",
                             "unreadable")
        if not is_archive(src):
            raise InputError(safe_text(src), "not an archive (.tgz, .tar.gz, .tar) or a folder", "unreadable")
        plan.tasks.append(Task("archive", [src], [label_root], os.path.getsize(src)))
    plan.tasks.sort(key=lambda t: t.labels[0])
    return plan


def _plan_folder(root: str, label_root: str, corpus: Corpus, plan: TaskPlan) -> None:
    frames: dict[str, list[tuple[str, str, str]]] = {}  # folder → [(path, label, relative path)]
    small: list[tuple[str, str, str]] = []
    listings: dict[str, dict[str, tuple[str, str]]] = {}  # folder → {role: (path, label)}
    for rel, full, problem in walk_folder(root):
        label = f"{label_root}/{safe_text(rel)}"
        if problem is not None:
            plan.problems.append(Problem(label, f"{problem}, not read", "unsafe_member"))
            continue
        entry = corpus.classify(rel)
        if isinstance(entry, Unknown):
            plan.problems.append(Problem(label, entry.message, "unknown_name"))
        elif entry is None:
            if is_archive(rel):
                plan.tasks.append(Task("archive", [full], [label], os.path.getsize(full)))
            elif os.path.basename(rel) == SYNTHETIC_MARKER:
                plan.synthetic = True
            else:
                ig = plan.ignored.get(label_root, Ignored(label_root, 0, ()))
                examples = ig.examples + (label,) if len(ig.examples) < _IGNORED_EXAMPLES else ig.examples
                plan.ignored[label_root] = Ignored(label_root, ig.count + 1, examples)
        elif entry.kind in (SEQUENCE, ARRAY):
            plan.tasks.append(Task("sequence", [full], [label], os.path.getsize(full), names=[rel]))
        elif entry.kind == FRAME:
            frames.setdefault(os.path.dirname(full), []).append((full, label, rel))
        elif entry.kind == LISTING:
            listings.setdefault(os.path.dirname(full), {})[entry.role] = (full, label)
        else:
            small.append((full, label, rel))
    for files in listings.values():
        _plan_listing(corpus, files, plan)
    for kind, groups in (("frames", list(frames.values())),
                         ("files", [small[i:i + _SMALL_BATCH] for i in range(0, len(small), _SMALL_BATCH)])):
        for files in groups:
            plan.tasks.append(Task(kind, [f for f, _, _ in files], [lb for _, lb, _ in files],
                                   sum(os.path.getsize(f) for f, _, _ in files), names=[r for _, _, r in files]))


def _plan_listing(corpus: Corpus, files: dict[str, tuple[str, str]], plan: TaskPlan) -> None:
    """A corpus' listing files ({role: (path, label)}): one 'listing' task per part the corpus
    cuts it into, one 'digest' task for the files themselves."""
    missing = [name for role, name in corpus.listing_files.items() if role not in files]
    if missing:
        _, label = next(iter(files.values()))
        are = "is" if len(missing) == 1 else "are"
        plan.problems.append(Problem(label, f"{' and '.join(missing)} {are} missing beside it; its sequences cannot "
                                     "be read", "unreadable"))
        return
    roles = list(corpus.listing_files)
    paths = [files[r][0] for r in roles]
    labels = [files[r][1] for r in roles]
    plan.tasks.append(Task("digest", paths, labels, sum(os.path.getsize(p) for p in paths)))
    try:
        parts = corpus.listing_parts(files)
    except InputError as exc:
        plan.problems.append(Problem(exc.source, exc.message, exc.reason))
        return
    for part in parts:
        plan.tasks.append(Task("listing", paths + [p for p, _ in part.reads], labels + [lb for _, lb in part.reads],
                               part.size, part=part.name, roles=roles))


def _item_id(label: str) -> str:
    return hashlib.sha256(label.encode()).hexdigest()[:12]


class _Stager:
    """Decodes entries of one task into the work folder and collects its marker record."""

    def __init__(self, corpus: Corpus, work: str, task: str) -> None:
        self.corpus = corpus
        self.work = work
        self.record = StagedTask(task)
        self.problems: list[Problem] = []
        self.staged: list[str] = []  # files written; made durable together before the marker

    def problem(self, source: str, message: str, reason: str, entry: Entry | None = None) -> None:
        self.record.problems.append(StagedProblem(source, message, reason) if entry is None else
                                    StagedProblem(source, message, reason, entry.kind, entry.subject, entry.seq))

    def ignore(self, label: str) -> None:
        self.record.ignored_count += 1
        if len(self.record.ignored) < _IGNORED_EXAMPLES:
            self.record.ignored.append(label)

    def read_input(self, path: str, label: str) -> bytes:
        data, digest = read_file_hashed(path, label)
        self.record.inputs.append(InputFile(label, len(data), digest))
        return data

    def flush_problems(self) -> None:
        for p in self.problems:
            self.problem(p.source, p.message, p.reason)
        self.problems.clear()

    # --- entries -----------------------------------------------------------------------------
    def entry(self, entry: Entry | Unknown | None, label: str, read: Callable[[], bytes]) -> None:
        if isinstance(entry, Unknown):
            self.problem(label, entry.message, "unknown_name")
            return
        if entry is None:
            if os.path.basename(label.rsplit(":", 1)[-1]) == SYNTHETIC_MARKER:
                self.record.synthetic = True
            else:
                self.ignore(label)
            return
        try:
            if entry.kind == OWN:
                self.corpus.stage_own(entry, label, read(), self)
            elif entry.kind == LISTING:
                self.problem(label, "a listing file inside an archive; give its folder instead", "unknown_name", entry)
            elif entry.kind == FRAME:
                self.problem(label, "loose frame inside an archive; frames must be packed one archive per "
                             "sequence or given as an extracted folder", "unknown_name", entry)
            else:
                self.stage_file(entry, label, read())
        except InputError as exc:
            self.problem(exc.source, exc.message, exc.reason, entry)

    def stage_file(self, entry: Entry, label: str, data: bytes) -> None:
        """A file of one of the engine's entry kinds."""
        stage = {SEQUENCE: self.sequence_archive, ARRAY: self.array_sequence, TEMPLATE: self.template,
                 AUDIO: self.audio}.get(entry.kind)
        if stage is not None:
            stage(entry, label, data)
        elif entry.kind == TEMPLATES:
            self.templates_pickle(label, data)
        elif entry.kind == TOPOLOGY:
            self.topology(label, data)
        else:
            raise InputError(label, f"a {entry.kind!r} entry is not a file the engine reads", "unknown_name")

    def sequence_archive(self, entry: Entry, label: str, data: bytes) -> None:
        frames: dict[int, tuple[str, bytes]] = {}
        problems: list[Problem] = []
        for m in iter_tar_bytes(data, label, problems):
            source = f"{label}:{m.name}"
            n = self.corpus.frame_number(m.name)
            if n is None:
                if os.path.basename(m.name).startswith("frame_"):
                    problems.append(Problem(source, "frame name is not numbered, ignored", "unknown_name"))
                continue
            if n in frames:
                raise InputError(source, f"frame {n} appears twice in the sequence", "unreadable")
            frames[n] = (source, m.read())
        for p in problems:
            self.problem(p.source, p.message, p.reason, entry)
        self.stage_frames(entry, label, frames, "tgz" if data[:2] == b"\x1f\x8b" else "tar")

    def stage_frames(self, entry: Entry, label: str, frames: dict[int, tuple[str, bytes]], container: str) -> None:
        start = frame_run(frames, label)  # any consecutive run: 0-, 1- or N-based
        numbers = sorted(frames)
        first_label, first = frames[start]
        v0 = self.corpus.decode_frame(first, first_label)

        def decoded():
            yield first_label, v0
            for n in numbers[1:]:
                src, data = frames[n]
                yield src, self.corpus.decode_frame(data, src)

        self._write_raw(entry, label, decoded(), len(numbers), v0.shape[0], container, start)

    def array_sequence(self, entry: Entry, label: str, data: bytes) -> None:
        """A whole sequence as one .npy, (T, 3V) or (T, V, 3), as the trainers' layout stores it."""
        arr = npy_view(data, label)
        if arr.ndim == 2 and arr.shape[1] % 3 == 0:
            arr = arr.reshape(arr.shape[0], -1, 3)
        if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] == 0 or arr.dtype.kind != "f":
            raise InputError(label, f"array {arr.dtype} {arr.shape}, expected (T, 3V) or (T, V, 3) floats",
                             "unreadable")
        self._write_raw(entry, label, ((f"{label}[{t}]", arr[t]) for t in range(len(arr))), arr.shape[0],
                        arr.shape[1], "array")

    def _write_raw(self, entry: Entry, label: str, frames, n_frames: int, n_vertices: int, container: str,
                   first_frame: int | None = None) -> None:
        """Stage (T, V, 3) float32 raw frames, written frame by frame: no whole array in memory;
        ``first_frame``: the number of the first, where the frames are numbered."""
        final = os.path.join(self.work, "raw", f"{entry.sequence.key}.{_item_id(label)}.npy")
        with replacing(final) as tmp, open(tmp, "wb") as out:
            out.write(npy_header(np.float32, (n_frames, n_vertices, 3)))
            for src, v in frames:
                if v.shape[0] != n_vertices:
                    raise InputError(src, f"{v.shape[0]} vertices, but the first frame has {n_vertices}",
                                     "vertex_count")
                if not np.isfinite(v).all():
                    raise InputError(src, "non-finite vertex coordinates (NaN or Inf)", "non_finite")
                out.write(np.ascontiguousarray(v, dtype="<f4").data)
        self.staged.append(final)
        self.record.scans.append(StagedScan(entry.sequence, label, container, n_frames, n_vertices,
                                            os.path.relpath(final, self.work), split=entry.split, fps=entry.fps,
                                            first_frame=first_frame))

    def templates_pickle(self, label: str, data: bytes) -> None:
        """``templates.pkl``: {subject: (V, 3)}, through the restricted unpickler only."""
        templates = load_restricted(bytes(data), label)
        if not isinstance(templates, dict):
            raise InputError(label, f"a {type(templates).__name__}, expected a dict of subject → (V, 3) array",
                             "unreadable")
        for subject in sorted(templates, key=str):
            src = safe_text(f"{label}[{subject}]")
            if not valid_subject_name(str(subject)):
                self.problem(src, f"subject name {str(subject)!r} is not usable ({SUBJECT_RULE})", "unknown_name")
                continue
            v = np.asarray(templates[subject])
            if v.ndim == 1 and v.size % 3 == 0:
                v = v.reshape(-1, 3)
            if v.ndim != 2 or v.shape[1] != 3 or v.dtype.kind != "f" or not np.isfinite(v).all():
                self.problem(src, f"template {v.dtype} {v.shape} is not (V, 3) finite floats", "unreadable",
                             Entry(TEMPLATE, str(subject)))
                continue
            self._stage_template(str(subject), src, v.astype(np.float64), None)

    def audio(self, entry: Entry, label: str, data: bytes) -> None:
        _, chunks = open_audio(data, label)  # the stored rate and width: not needed once decoded
        self._stage_audio(entry, label, chunks)

    def stage_audio_array(self, entry: Entry, label: str, samples: np.ndarray, rate: int) -> None:
        _, chunks = open_array(samples, rate, label)
        self._stage_audio(entry, label, chunks)

    def stage_rows(self, entry: Entry, label: str, stack: np.ndarray, path: str, stack_label: str,
                   rows: list[int], first_frame: int | None = None) -> None:
        """Check a sequence's rows (finite) and record them in place of a staged copy: stage 2
        reads them straight from the memory-mapped stack, which is never modified; ``first_frame``:
        the number of the frame of the first row, where the listing numbers them."""
        for i in range(0, len(rows), 64):
            chunk = stack[rows[i:i + 64]]
            if not np.isfinite(chunk).all():
                bad = rows[i + int(np.nonzero(~np.isfinite(chunk).all(axis=(1, 2)))[0][0])]
                raise InputError(f"{stack_label}[{bad}]", "non-finite vertex coordinates (NaN or Inf)", "non_finite")
        self.record.scans.append(StagedScan(entry.sequence, label, ROWS, len(rows), int(stack.shape[1]),
                                            os.path.abspath(path), tuple(rows), entry.split, entry.fps, first_frame))

    def stage_motion(self, entry: Entry, label: str, motion: np.ndarray, names: tuple[str, ...],
                     representation: Representation, shape: np.ndarray | None = None) -> None:
        """A (T, C) motion of weights or parameters (``fxh_data.corpora.Sink.stage_motion``): its
        columns matched to ``representation``'s channels by name, every value checked (finite in
        float32; within the declared range), staged as (T, C) float32 in the channels' order.
        InputError (one line naming ``label`` and, for a value, the channel and the 0-based frame)."""
        try:
            representation.check("its declared representation")
        except DatasetError as exc:
            raise InputError(label, str(exc), "unreadable") from None
        if representation.is_vertices:
            raise InputError(label, "a motion of vertices is staged as frames, not as channels", "unreadable")
        arr = np.asarray(motion)
        if arr.ndim != 2 or arr.dtype.kind not in "fiu" or len(arr) == 0:
            raise InputError(label, f"motion {arr.dtype} {arr.shape}: expected (T, C) numbers, T ≥ 1", "unreadable")
        if arr.shape[1] != len(names):
            raise InputError(label, f"motion has {arr.shape[1]} columns but {len(names)} channel names are given",
                             "unreadable")
        kept = shape_coefficients(label, shape, representation)
        target = ChannelSet(representation.channel_set or representation.model, representation.channels)
        order = order_into(list(names), target, label)
        source = arr[:, order]  # the channels' order; (T, C) of the bytes read
        with np.errstate(over="ignore", invalid="ignore"):
            staged = source.astype("<f4")
        bad = np.argwhere(~np.isfinite(staged))
        if len(bad):
            t, c = (int(i) for i in bad[0])
            what = "not finite" if not np.isfinite(source[t, c]) else "beyond float32"
            raise InputError(label, f"channel {names[order[c]]!r}, frame {t}: value {source[t, c].item()!r} is {what}",
                             "non_finite")
        if representation.range is not None:
            low, high = representation.range
            bad = np.argwhere((source < low) | (source > high))
            if len(bad):
                t, c = (int(i) for i in bad[0])
                raise InputError(label, f"channel {names[order[c]]!r}, frame {t}: weight {source[t, c].item()!r} "
                                 f"is outside the declared range [{low:g}, {high:g}]", "out_of_range")
        final = os.path.join(self.work, "raw", f"{entry.sequence.key}.{_item_id(label)}.npy")
        write_bytes(final, npy_header(np.float32, staged.shape) + staged.tobytes(), durable=False)
        self.staged.append(final)
        moved = tuple(order) != tuple(range(len(order)))
        self.record.scans.append(StagedScan(entry.sequence, label, MOTION_CONTAINER, len(staged), 0,
                                            os.path.relpath(final, self.work), split=entry.split, fps=entry.fps,
                                            representation=representation,
                                            source_order=tuple(order) if moved else None, shape=kept))

    def _stage_audio(self, entry: Entry, label: str, chunks) -> None:
        """Stage 16 kHz float32 ``chunks`` as one (N,) .npy, written as they come: the audio is
        never whole in memory. Its header goes first with length 0 and is rewritten in place at
        the end (numpy pads a 1-D float32 header to 128 bytes for any length an .npy can hold)."""
        final = os.path.join(self.work, "audio", f"{entry.sequence.key}.{_item_id(label)}.npy")
        samples = 0
        with replacing(final) as tmp, open(tmp, "wb") as out:
            out.write(npy_header(np.float32, (0,)))
            for chunk in chunks:
                out.write(np.ascontiguousarray(chunk, dtype="<f4").data)
                samples += len(chunk)
            out.seek(0)
            out.write(npy_header(np.float32, (samples,)))
        self.staged.append(final)
        self.record.audio.append(StagedAudio(entry.sequence, label, samples, os.path.relpath(final, self.work),
                                             entry.split, entry.fps))

    def template(self, entry: Entry, label: str, data: bytes) -> None:
        verts, faces = read_mesh(data, label)
        self._stage_template(entry.subject, label, verts, faces)

    def topology(self, label: str, data: bytes) -> None:
        """A mesh whose faces serve the templates that come without any (templates.pkl)."""
        verts, faces = read_mesh(data, label)
        if faces is None:
            raise InputError(label, "topology mesh has no faces", "unreadable")
        self._stage_template("", label, verts, faces, topology=True)

    def _stage_template(self, subject: str, label: str, verts: np.ndarray, faces: np.ndarray | None,
                        topology: bool = False) -> None:
        final = os.path.join(self.work, "templates", f"{subject or 'topology'}.{_item_id(label)}.npz")
        arrays = {"vertices": verts}
        if faces is not None:
            arrays["faces"] = faces.astype(np.int32)
        write_bytes(final, npz_bytes(arrays), durable=False)
        self.staged.append(final)
        (self.record.topologies if topology else self.record.templates).append(
            StagedTemplate(subject, label, len(verts), 0 if faces is None else len(faces),
                           os.path.relpath(final, self.work)))


def shape_coefficients(label: str, shape: np.ndarray | None,
                       representation: Representation) -> tuple[float, ...] | None:
    """A FLAME subject's shape coefficients as staged: (S,) finite in float32, S the
    representation's ``shape`` (None where it keeps none); InputError naming ``label`` otherwise."""
    want = representation.shape or 0
    if shape is None:
        if want:
            raise InputError(label, f"no shape coefficients, but the representation keeps {want}", "unreadable")
        return None
    arr = np.asarray(shape)
    if arr.shape != (want,) or arr.dtype.kind not in "fiu" or not want:
        raise InputError(label, f"shape coefficients {arr.dtype} {arr.shape}, expected ({want},) numbers",
                         "unreadable")
    with np.errstate(over="ignore", invalid="ignore"):
        kept = arr.astype(np.float32)
    if not np.isfinite(kept).all():
        raise InputError(label, f"shape coefficient {int(np.nonzero(~np.isfinite(kept))[0][0])} is not finite",
                         "non_finite")
    return tuple(float(v) for v in kept)


def marker_path(work: str, task: Task) -> str:
    return os.path.join(work, "tasks", f"{task.id}.json")


def run_task(task: Task, corpus_name: str, work: str, progress: Callable[[int], None] | None = None) -> StagedTask:
    """Stage one task; writes and returns its marker."""
    corpus = get_corpus(corpus_name)
    st = _Stager(corpus, work, task.id)
    if task.kind == "archive":
        path, label = task.paths[0], task.labels[0]
        reader = ArchiveReader(path, label, progress)
        seen: set[str] = set()
        try:
            for m in reader.members(st.problems):
                st.flush_problems()
                source = f"{label}:{safe_text(m.name)}"
                if m.name in seen:  # tar allows it; fxh reads front to back and keeps the first
                    st.problem(source, "the same member appears again later in the archive; its first copy is "
                               "used", "duplicate")
                    continue
                seen.add(m.name)
                st.entry(corpus.classify(m.name), source, m.read)
        except InputError as exc:
            st.problem(exc.source, exc.message, exc.reason)
        st.flush_problems()
        if not reader.sha256:  # damaged archive: hash it whole for the provenance
            reader.size, reader.sha256 = digest_file(path)
        st.record.inputs.append(InputFile(label, reader.size, reader.sha256))
    elif task.kind == "listing":
        try:
            corpus.stage_listing(task.part, task.listing(), st)
        except InputError as exc:
            st.problem(exc.source, exc.message, exc.reason)
        if progress:
            progress(task.size)
    elif task.kind == "digest":
        for path, label in zip(task.paths, task.labels, strict=True):
            size, digest = digest_file(path, progress)
            st.record.inputs.append(InputFile(label, size, digest))
    elif task.kind == "frames":
        first = corpus.classify(task.names[0])
        frames: dict[int, tuple[str, bytes]] = {}
        try:
            for path, label, name in zip(task.paths, task.labels, task.names, strict=True):
                data, digest = read_file_hashed(path, label)
                st.record.inputs.append(InputFile(label, len(data), digest))
                n = corpus.classify(name).frame
                if n in frames:
                    raise InputError(label, f"frame {n} appears twice in the sequence", "unreadable")
                frames[n] = (label, data)
                if progress:
                    progress(len(data))
            st.stage_frames(first, os.path.dirname(task.labels[0]), frames, "frames")
        except InputError as exc:
            st.problem(exc.source, exc.message, exc.reason, first)
    else:
        for path, label, name in zip(task.paths, task.labels, task.names, strict=True):
            try:
                data, digest = read_file_hashed(path, label)
            except InputError as exc:  # too large, or replaced by a special file since it was planned
                st.problem(exc.source, exc.message, exc.reason, corpus.classify(name))
                continue
            st.record.inputs.append(InputFile(label, len(data), digest))
            st.entry(corpus.classify(name), label, lambda d=data: d)
            if progress:
                progress(len(data))
    # One fsync pass at the end: the kernel has been writing the files back meanwhile, and the
    # marker (itself fsynced) must never claim a file that a power loss could take back.
    for path in st.staged:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    write_json(marker_path(work, task), st.record.to_json())
    crash_point("task")
    return st.record
