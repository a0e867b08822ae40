"""ARTalk's training layout (FLAME parameters at 25 fps), read from its folder.

What ARTalk's repository (github:xg-chu/ARTalk) says, file by file:

- ``README.md`` (main): a style motion is "``50*106`` dimensional data … ``106`` is ``100``
  expression code and ``6`` pose code (base+jaw)", tracked with EMICA (GAGAvatar_track);
  ``artalk/modules/bitwise_vae.py`` splits a motion as ``[..., :100]`` expression and
  ``[..., 100:]`` the 6 pose numbers it hands to FLAME as ``pose_params``, whose first 3 are the
  global rotation and last 3 the jaw (``artalk/flame_model/FLAME.py``: ``full_pose =
  cat(pose[:, :3], neck, pose[:, 3:], eyes)``); ``artalk/GAGAvatar/models.py`` reads
  ``motion_code[:, 100:103]`` as the head rotation and ``[:, 103:]`` as the jaw. So a motion is
  ``exp_000…exp_099, global_rx/ry/rz, jaw_rx/ry/rz``: ``Representation.flame(version, 100,
  ("global", "jaw"))``, axis-angle radians. The FLAME model is ``assets/FLAME_with_eye.pt``
  (licence-gated, provided by the user); the repository names no FLAME version. fxh records
  ``FLAME_VERSION`` 2020, the tracker's: EMICA combines DECA, EMOCA, SPECTRE and MICA
  (radekd91/inferno ``inferno_apps/FaceReconstruction/README.md``) and MICA needs "the FLAME2020
  model" (Zielon/MICA ``README.md``); ARTalk itself does not say it.
- The files: ``metadata.json``, ``audios/<name>.wav`` (16 kHz mono) and ``motions/<name>.npy``
  ((T, 106) float, 25 fps), as ``TRAINING.md`` and ``dataset.py`` of pull request #23
  (refs/pull/23/head, not merged) lay them out; its ``metadata.json`` is a list of
  ``{"audio_path": "audios/x.wav", "motion_path": "motions/x.npy", "duration": seconds}``.
- The maintainer's own training code (``train_code/README.md``, ``train_code/core/data/
  artalk_data.py``) keeps the clips in an LMDB (``audio`` 16 kHz, ``motioncode``) and a
  ``metadata.json`` of splits: ``{"train": [[clip_key, seq_length], …], "val": …, "test": …}``.
  fxh reads that form too, each clip as ``audios/<clip_key>.wav`` and ``motions/<clip_key>.npy``
  (the LMDB itself is not read), and its splits become the dataset's ``given`` preset; a motion
  of another length than its ``seq_length`` is reported.

Every clip is subject ``SUBJECT`` (ARTalk's data names no speakers), sequence ``<name>``. A bad
record of ``metadata.json`` (no such file, a path outside the folder, a name fxh cannot use, a
clip listed twice, a motion of another width than 106, non-finite numbers) is reported in one
line naming it; the other clips are prepared.
"""

from __future__ import annotations

import json
import math
import os
import posixpath
from dataclasses import dataclass, field, replace

import numpy as np

from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    LISTING,
    SUBJECT_RULE,
    Corpus,
    Entry,
    Identity,
    ListingPart,
    Sink,
    Unknown,
    register,
    valid_free_sequence_name,
)
from fxh_data.dataset.shards import read_npy_header
from fxh_data.errors import InputError
from fxh_data.io.archive import read_file_hashed
from fxh_data.io.names import safe_text
from fxh_data.motion.representation import FLAME_KEPT_DEFAULT, Representation

METADATA = "metadata.json"
AUDIOS, MOTIONS = "audios", "motions"
SPLITS = ("train", "val", "test")  # the maintainer's loader asserts these
FPS = 25  # ARTalk's MOTION_FPS (train_code/configs/*.yaml)
EXPRESSION = 100
FLAME_VERSION = "2020"
REPRESENTATION = Representation.flame(FLAME_VERSION, EXPRESSION, FLAME_KEPT_DEFAULT)
SUBJECT = "ARTalk"
MAX_METADATA_BYTES = 64 * 2**20
_NPY_HEAD = 1 << 16  # the longest .npy header a real array needs, with room to spare
_SHOWN = 60  # characters of a bad value that a message shows
_PARSED: dict[tuple, list] = {}  # (path, size, mtime) → its records: every part of one metadata.json reads them once


@dataclass(frozen=True)
class Clip:
    """One record of ``metadata.json``: its ``name`` (the sequence), the ``audio`` and
    ``motion`` files ('/'-separated, relative to the metadata's folder), the ``split`` it is in
    ('' for none), the ``frames`` the metadata claims (None where it says none) and ``where``
    the record is ('metadata.json[train][0]')."""

    name: str
    audio: str
    motion: str
    split: str = ""
    frames: int | None = None
    where: str = field(default="", compare=False)


@dataclass(frozen=True)
class BadClip:
    """A record that cannot be read: ``source`` ('metadata.json[train][3]'), its ``message``
    and the ``reason`` code."""

    source: str
    message: str
    reason: str = "unreadable"


def _shown(value) -> str:
    text = safe_text(json.dumps(value) if not isinstance(value, str) else repr(value))
    return text[:_SHOWN] + ("…" if len(text) > _SHOWN else "")


def _relative(path, source: str) -> str:
    """A record's path, checked: relative, '/'-separated, inside the folder."""
    if not isinstance(path, str) or not path:
        raise InputError(source, f"path {_shown(path)} is no file name")
    norm = posixpath.normpath(path)
    if "\\" in path or posixpath.isabs(path) or norm == ".." or norm.startswith("../") or "\x00" in path:
        raise InputError(source, f"path {_shown(path)} is outside the metadata's folder")
    return norm


def _named(name: str, source: str) -> str:
    if not valid_free_sequence_name(name):
        raise InputError(source, f"clip name {_shown(name)} is not usable ({SUBJECT_RULE})", "unknown_name")
    return name


def _record(value, source: str, split: str) -> Clip:
    if split:  # the maintainer's [clip_key, seq_length]
        if (not isinstance(value, list) or len(value) != 2 or not isinstance(value[0], str)
                or isinstance(value[1], bool) or not isinstance(value[1], int) or value[1] < 1):
            raise InputError(source, f"{_shown(value)} is not [clip_key, seq_length ≥ 1]")
        name = _named(value[0], source)
        return Clip(name, f"{AUDIOS}/{name}.wav", f"{MOTIONS}/{name}.npy", split, value[1])
    if not isinstance(value, dict) or not {"audio_path", "motion_path"} <= set(value):
        raise InputError(source, f"{_shown(value)} is not {{\"audio_path\": …, \"motion_path\": …}}")
    motion = _relative(value["motion_path"], source)
    stem = posixpath.basename(motion)
    return Clip(_named(stem[:-4] if stem.lower().endswith(".npy") else stem, source),
                _relative(value["audio_path"], source), motion)


def parse_metadata(data: bytes, source: str) -> list[Clip | BadClip]:
    """``metadata.json`` (either form of the module docstring) → one Clip or BadClip per record,
    in the file's order (splits in ``SPLITS`` order); InputError (one line) for a file that is
    neither form."""
    if len(data) > MAX_METADATA_BYTES:
        raise InputError(source, f"{len(data)} bytes, more than the {MAX_METADATA_BYTES} a metadata.json may have")
    try:
        doc = json.loads(data.decode("utf-8-sig"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(source, f"not JSON ({exc})") from None
    if isinstance(doc, list):
        records = [(f"{source}[{i}]", value, "") for i, value in enumerate(doc)]
    elif isinstance(doc, dict) and doc and all(isinstance(v, list) for v in doc.values()):
        unknown = [k for k in doc if k not in SPLITS]
        if unknown:
            raise InputError(source, f"split {_shown(unknown[0])} is not one of {', '.join(SPLITS)}")
        records = [(f"{source}[{split}][{i}]", value, split) for split in SPLITS for i, value in
                   enumerate(doc.get(split, []))]
    else:
        raise InputError(source, "neither a list of {audio_path, motion_path} records nor "
                         "{\"train\"/\"val\"/\"test\": [[clip_key, seq_length], …]}")
    out: list[Clip | BadClip] = []
    first: dict[str, str] = {}
    for where, value, split in records:
        try:
            clip = _record(value, where, split)
        except InputError as exc:
            out.append(BadClip(exc.source, exc.message, exc.reason))
            continue
        if clip.name in first:
            out.append(BadClip(where, f"clip {clip.name!r} again (first at {first[clip.name]}); not read",
                               "duplicate"))
            continue
        first[clip.name] = where
        out.append(replace(clip, where=where))
    return out


def read_motion(data: bytes, source: str, frames: int | None = None) -> np.ndarray:
    """A ``motions/<name>.npy`` (its bytes) → (T, 106) float32; the shape its header claims is
    checked against the bytes there before anything is allocated. InputError for another shape,
    no frames, non-finite numbers, or ``frames`` (the metadata's seq_length) disagreeing with T."""
    try:
        _, dtype, shape, fortran, offset = read_npy_header(bytes(data[:_NPY_HEAD]))
    except (ValueError, EOFError, SyntaxError) as exc:
        raise InputError(source, f"not a readable .npy ({exc})") from None
    if dtype.kind != "f" or len(shape) != 2 or shape[1] != REPRESENTATION.width or shape[0] == 0:
        raise InputError(source, f"array {dtype} {shape}, expected (T, {REPRESENTATION.width}) floats: "
                         f"{EXPRESSION} expression and 6 pose numbers (global, jaw) a frame")
    count = math.prod(shape)
    if offset + count * dtype.itemsize != len(data):
        raise InputError(source, f"the .npy header claims {shape} {dtype} ({count * dtype.itemsize} bytes) but "
                         f"{len(data) - offset} bytes follow it")
    motion = np.frombuffer(data, dtype, count, offset).reshape(shape, order="F" if fortran else "C")
    if frames is not None and frames != shape[0]:
        raise InputError(source, f"{shape[0]} frames, but metadata.json gives seq_length {frames}")
    bad = np.nonzero(~np.isfinite(motion).all(axis=1))[0]
    if len(bad):
        raise InputError(f"{source}[{int(bad[0])}]", "non-finite parameters (NaN or Inf)", "non_finite")
    return motion.astype(np.float32)


def _records(path: str, label: str) -> list[Clip | BadClip]:
    """``parse_metadata`` of the file at ``path``, parsed once per process while it stays the same."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
    if key not in _PARSED:
        _PARSED.clear()
        _PARSED[key] = parse_metadata(read_file_hashed(path, label)[0], label)
    return _PARSED[key]


@register
class ARTalk(Corpus):
    name = "artalk"
    layout = "ARTalk's training layout (metadata.json, audios/<name>.wav, motions/<name>.npy (T, 106) at 25 fps)"
    source_fps = FPS
    default_fps = FPS
    listing_files = {"metadata": METADATA}
    emotions = None  # clips carry no emotion labels: every sample is neutral

    def classify(self, path: str) -> Entry | Unknown | None:
        return Entry(LISTING, "", role="metadata") if path.rsplit("/", 1)[-1] == METADATA else None

    def listing_parts(self, files: dict[str, tuple[str, str]]) -> list[ListingPart]:
        """One part per record of metadata.json (a bad one too: it is reported when staged)."""
        path, label = files["metadata"]
        folder, shown = os.path.dirname(path), posixpath.dirname(label)
        parts = []
        for i, clip in enumerate(_records(path, label)):
            rels = () if isinstance(clip, BadClip) else (clip.audio, clip.motion)
            reads = [(os.path.join(folder, *rel.split("/")), posixpath.join(shown, rel)) for rel in rels]
            reads = [(p, lb) for p, lb in reads if os.path.isfile(p)]
            parts.append(ListingPart(str(i), sum(os.path.getsize(p) for p, _ in reads), tuple(reads)))
        return parts

    def stage_listing(self, part: str, files: dict[str, tuple[str, str]], sink: Sink) -> None:
        """One clip: its audio and its motion, each reported on its own where it is bad."""
        path, label = files["metadata"]
        clip = _records(path, label)[int(part)]
        if isinstance(clip, BadClip):
            sink.problem(clip.source, clip.message, clip.reason)
            return
        folder, shown = os.path.dirname(path), posixpath.dirname(label)
        identity = Identity()
        for kind, rel in ((AUDIO, clip.audio), (ARRAY, clip.motion)):
            entry = Entry(kind, SUBJECT, clip.name, identity=identity, split=clip.split, fps=FPS)
            source, full = posixpath.join(shown, rel), os.path.join(folder, *rel.split("/"))
            try:
                if not os.path.lexists(full):
                    raise InputError(source, f"no such file (listed at {clip.where})", "unreadable")
                data = sink.read_input(full, source)
                if kind == AUDIO:
                    sink.stage_file(entry, source, data)
                else:
                    names = REPRESENTATION.channels
                    sink.stage_motion(entry, source, read_motion(data, source, clip.frames), names, REPRESENTATION)
            except InputError as exc:
                sink.problem(exc.source, exc.message, exc.reason, entry)
