"""VOCASET as distributed (docs/facts.md §7), read from its folder:

- ``data_verts.npy``: every frame of every sequence, (N, 5023, 3), 60 fps, FLAME topology,
  metres; memory-mapped, never loaded whole;
- ``subj_seq_to_idx.pkl``: subject → ``sentenceNN`` → frame number → row of ``data_verts.npy``;
- ``raw_audio_fixed.pkl``: subject → ``sentenceNN`` → {``audio``: samples, ``sample_rate``: Hz};
- ``templates.pkl``: subject → (5023, 3) neutral template;
- the FLAME topology as a ``.ply`` the user adds (e.g. VOCA's ``FLAME_sample.ply``), anywhere
  below the folder: ``templates.pkl`` has vertices only.

The pickles are read through the restricted unpickler only. Recipes take every 2nd frame
(60 → 30 fps), starting with the first; fxh does the same in ``prepare`` (``--fps``), with the
frames in frame-number order. ``sentenceNN`` becomes sequence ``NN`` (all neutral, sentence id
NN), so keys read ``FaceTalk_170728_03272_TA_01``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable

import numpy as np

from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    LISTING,
    OWN,
    SUBJECT_RULE,
    TEMPLATES,
    TOPOLOGY,
    Corpus,
    CorpusSpace,
    Entry,
    ListingPart,
    Sink,
    Unknown,
    register,
    valid_subject_name,
)
from fxh_data.corpora.numbering import frame_run
from fxh_data.errors import InputError
from fxh_data.io.names import safe_text
from fxh_data.io.safe_pickle import load_restricted
from fxh_data.prepare.splits import VOCASET

SOURCE_FPS = 60
DEFAULT_FPS = 30
VERTICES = "data_verts.npy"
INDEX = "subj_seq_to_idx.pkl"
AUDIO_PICKLE = "raw_audio_fixed.pkl"

_SENTENCE = re.compile(r"^sentence(\d{2})$")
_TOPOLOGY = re.compile(r"\.ply$", re.I)
_TEMPLATES = re.compile(r"(?:^|/)templates\.pkl$")


def sequence_name(name: str) -> str | None:
    """'sentence07' → '07'; None for anything else (VOCASET has sentences 01–40)."""
    m = _SENTENCE.match(name)
    return m[1] if m and 1 <= int(m[1]) <= 40 else None


def _load_index(path: str, label: str) -> dict:
    """subj_seq_to_idx.pkl: {subject: {sequence: {frame: row}}}; the levels below the subjects
    are checked per subject and sequence, so one bad entry loses only itself."""
    with open(path, "rb") as f:
        index = load_restricted(f.read(), label)
    if not isinstance(index, dict):
        raise InputError(label, "expected a dict of subject → {sequence → {frame → row}}", "unreadable")
    return index


def _each_sequence(seqs, label: str, subject: str, kind: str, stage: Callable, sink: Sink) -> None:
    """Stage each ``sentenceNN → value`` of one subject's dict in a VOCASET pickle; a bad name or
    value is reported against that sequence and the others go on."""
    if not valid_subject_name(subject):
        sink.problem(safe_text(f"{label}[{subject}]"), f"subject name {subject!r} is not usable ({SUBJECT_RULE})",
                     "unknown_name")
        return
    if not isinstance(seqs, dict):
        sink.problem(f"{label}[{subject}]", f"a {type(seqs).__name__}, expected a dict of sequences", "unreadable")
        return
    for name in sorted(seqs, key=str):
        src = safe_text(f"{label}[{subject}][{name}]")
        seq = sequence_name(str(name))
        if seq is None:
            sink.problem(src, f"unknown sequence name {name!r}", "unknown_name")
            continue
        entry = Entry(kind, subject, seq)
        try:
            stage(entry, src, seqs[name])
        except InputError as exc:
            sink.problem(exc.source, exc.message, exc.reason, entry)


@register
class VOCASET(Corpus):
    name = "vocaset"
    layout = "VOCASET as distributed (data_verts.npy, subj_seq_to_idx.pkl, raw_audio_fixed.pkl, templates.pkl, a .ply)"
    space = CorpusSpace("m", 1.0, up="Y", front="Z")  # FLAME: y up, looking along +z
    topology = "flame"  # FLAME's 5,023 vertices
    source_fps = SOURCE_FPS
    default_fps = DEFAULT_FPS
    split_presets = (VOCASET,)
    listing_files = {"verts": VERTICES, "index": INDEX}

    def classify(self, path: str) -> Entry | Unknown | None:
        base = path.rsplit("/", 1)[-1]
        if base == VERTICES:
            return Entry(LISTING, "", role="verts")
        if base == INDEX:
            return Entry(LISTING, "", role="index")
        if base == AUDIO_PICKLE:
            return Entry(OWN, "")
        if _TEMPLATES.search(path):
            return Entry(TEMPLATES, "")
        if _TOPOLOGY.search(base):
            return Entry(TOPOLOGY, "")
        return None

    def listing_parts(self, files: dict[str, tuple[str, str]]) -> list[ListingPart]:
        """One part per subject of the index."""
        (verts, _), (index, label) = files["verts"], files["index"]
        subjects = _load_index(index, label)
        rows = {s: sum(len(f) for f in seqs.values() if isinstance(f, dict)) if isinstance(seqs, dict) else 0
                for s, seqs in subjects.items()}
        frame_bytes = os.path.getsize(verts) / max(1, sum(rows.values()))  # progress-bar sizes only
        return [ListingPart(str(subject), int(rows[subject] * frame_bytes)) for subject in subjects]

    def stage_listing(self, part: str, files: dict[str, tuple[str, str]], sink: Sink) -> None:
        """One subject's sequences out of the memory-mapped data_verts.npy, frames in
        frame-number order."""
        (verts_path, verts_label), (index_path, index_label) = files["verts"], files["index"]
        try:
            stack = np.load(verts_path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(verts_label, f"not a readable .npy ({exc})", "unreadable") from None
        if stack.ndim == 2 and stack.shape[1] % 3 == 0:
            stack = stack.reshape(stack.shape[0], -1, 3)
        if stack.ndim != 3 or stack.shape[2] != 3 or stack.dtype.kind != "f":
            raise InputError(verts_label, f"array {stack.dtype} {stack.shape}, expected (N, V, 3) floats", "unreadable")

        def stage(entry: Entry, src: str, frames) -> None:
            if not isinstance(frames, dict) or not frames:
                raise InputError(src, "expected a non-empty dict of frame → row", "unreadable")
            if not all(isinstance(n, (int, np.integer)) for n in frames):
                raise InputError(src, "frame numbers are not integers", "unreadable")
            start = frame_run(frames, src)
            rows = [frames[n] for n in sorted(frames)]
            bad = next((r for r in rows if not isinstance(r, (int, np.integer)) or not 0 <= r < len(stack)), None)
            if bad is not None:
                raise InputError(src, f"row {bad!r} is outside {verts_label} ({len(stack)} rows)", "unreadable")
            sink.stage_rows(entry, src, stack, verts_path, verts_label, [int(r) for r in rows], int(start))

        _each_sequence(_load_index(index_path, index_label).get(part, {}), index_label, part, ARRAY, stage, sink)

    def stage_own(self, entry: Entry, label: str, data: bytes, sink: Sink) -> None:
        """raw_audio_fixed.pkl: {subject: {sequence: {'audio': samples, 'sample_rate': Hz}}}."""
        audio = load_restricted(bytes(data), label)
        if not isinstance(audio, dict):
            raise InputError(label, "expected a dict of subject → {sequence → {audio, sample_rate}}", "unreadable")

        def stage(entry: Entry, src: str, rec) -> None:
            if not isinstance(rec, dict) or "audio" not in rec or "sample_rate" not in rec:
                raise InputError(src, "expected {'audio': samples, 'sample_rate': Hz}", "unreadable")
            try:
                rate = int(rec["sample_rate"])
            except (TypeError, ValueError, OverflowError):
                raise InputError(src, f"sample_rate {rec['sample_rate']!r:.40} is not a number of Hz",
                                 "unreadable") from None
            sink.stage_audio_array(entry, src, np.asarray(rec["audio"]), rate)

        for subject in sorted(audio, key=str):
            _each_sequence(audio[subject], label, str(subject), AUDIO, stage, sink)
