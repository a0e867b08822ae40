"""Epic's Live Link Face app recordings (ARKit-52 weights), read as the app writes them.

The app stores each take in a folder of its own (``<YYYYMMDD>_<slate>_<take>/``). Unreal Engine's
own reader of those folders (``LiveLinkFaceMetadata.cpp`` of the MetaHuman capture source /
CaptureManager, ``FLiveLinkFaceStaticFileNames`` and ``FLiveLinkFaceTakeMetadata``) names the files:

- ``<slate>_<take>_<subject>.csv``: the weights, one row per frame (a calibrated take writes
  ``…_cal.csv``, ``…_neutral.csv`` and ``…_raw.csv`` instead; fxh reads ``…_cal.csv``);
- ``<slate>_<take>_<subject>.mov``: the reference video, whose audio track is the take's audio
  (``Audio.Path = GetVideoFilePath()`` there; ``audio_metadata.json``: 44.1 kHz mono 16-bit);
- ``take.json`` (``slate``, ``take``, ``subject``, ``frames``, ``date``, ``deviceModel``…),
  ``video_metadata.json`` (``FrameRate``: 30 or 60), ``audio_metadata.json``, ``frame_log.csv``,
  ``thumbnail.jpg``: not used (counted as ignored).

The CSV (real takes: alexdjulin/LiveLinkFace-CSV-Retarget-For-Motionbuilder ``anim/*.csv``): a
header ``Timecode,BlendShapeCount,`` the 52 ARKit names (``ARKIT52``), then the 9 rotations
``LIVE_LINK_ROTATIONS`` (radians); rows such as ``13:13:04:31.652,61,0.1236…``: the timecode
``HH:MM:SS:FF.fff`` (FF the frame within the second, .fff the sub-frame), BlendShapeCount the
numbers after it (52 + 9 = 61). The timecode runs at 30 or 60 frames a second ("iPhone timecode
is never drop frame - always either 30 or 60 fps", the same file): 60 when a row's FF reaches 30,
else 30. Rows advance by a constant step of k timecode frames (k = 2 in those takes: 30 rows a
second on a 60 fps timecode); the take's rate is 60/k or 30/k, an integer.

fxh reads:

- the weights by column name, never by position (a take whose columns are in another order
  reads the same), as ``Representation.weights_of(ARKIT52, "arkit52", (0, 1))``; names are
  case-blind (``channels.order_into``);
- the rotations: parsed and checked (numbers, finite) with the rest of the row, kept in the
  parsed ``Take``, and not part of the dataset's motion (weights only): they are no weights;
- the audio: ``<slate>_<take>_<subject>.wav`` beside the CSV where the user put one, else the
  ``.mov``'s audio track, decoded with PyAV (``pip install 'fxh[livelink]'``; without it the
  ``.mov`` is reported in one line and the take has no audio). Where both are there the ``.wav``
  is the take's audio and the ``.mov`` is reported as a duplicate (``plan.VIDEO_SUFFIXES``).

A bad CSV (a row of the wrong width, a cell that is no number, a timecode that goes backwards
or skips, a BlendShapeCount that disagrees with the columns, a missing or repeated channel, a
header repeated inside, a line longer than ``MAX_LINE`` bytes) is reported in one line naming
the file and the row or channel; the other takes are prepared. The sample is subject
``<subject>`` (the Live Link subject name the file names end with), sequence ``<slate>_<take>``.
"""

from __future__ import annotations

import io
import os
import re
from dataclasses import dataclass, replace

import numpy as np

from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    OWN,
    SUBJECT_RULE,
    Corpus,
    Entry,
    Identity,
    Sink,
    Unknown,
    register,
    valid_free_sequence_name,
    valid_subject_name,
)
from fxh_data.errors import InputError
from fxh_data.io.archive import file_kind, walk_folder
from fxh_data.motion.channels import ARKIT52, KNOWN_SETS, LIVE_LINK_ROTATIONS, WEIGHT_RANGE, order_into
from fxh_data.motion.representation import Representation

TIMECODE, COUNT = "Timecode", "BlendShapeCount"
REPRESENTATION = Representation.weights_of(ARKIT52, "arkit52", WEIGHT_RANGE)
TIMECODE_RATES = (30, 60)  # the app's timecode rates (frames a second; never drop frame)
FRAME_LOG = "frame_log.csv"  # the app's log of video, depth and audio frames: not used
MAX_LINE = 1 << 16  # bytes: a real row is about 700, the header about 1,100
MAX_CSV_BYTES = 1 << 30  # a take's CSV: about 40 bytes a number, 61 numbers a frame, 60 frames a second
MAX_AUDIO_SECONDS = 6 * 3600  # of a .mov's audio track: no take is longer
RATE_PEEK = 1 << 18  # bytes of a CSV that ``source_rate`` reads: more than 2 s of rows, so FF has wrapped
DEFAULT_FPS = 30
_SHOWN = 40  # characters of a bad cell that a message shows
_TIMECODE = re.compile(r"^(\d{2}):(\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,6}))?$")
_ROTATION_KEYS = {n.casefold(): n for n in LIVE_LINK_ROTATIONS}
# The take's files: <slate>_<take>_<subject>{.csv,_cal.csv,.wav,.mov}; the slate is the shortest
# prefix followed by _<digits>_ (Live Link Face numbers takes; subjects such as Timothys_iPhone hold '_').
_TAKE_FILE = re.compile(r"^(?P<slate>.+?)_(?P<take>\d{1,9})_(?P<subject>.+?)(?P<suffix>_cal|_neutral|_raw)?"
                        r"\.(?P<ext>csv|wav|mov)$", re.I)


@dataclass(frozen=True)
class Take:
    """One parsed take's CSV: ``names``, the 52 weight columns' names in the CSV's order;
    ``weights`` (T, 52) float32 in that order; ``rotations`` (T, R) float32 radians, R of
    ``LIVE_LINK_ROTATIONS`` in ``rotation_names``' order (R = 0 where the CSV has none);
    ``frames`` (T,) int64: each row's timecode as a frame count at ``timecode_rate``, from
    midnight; ``step``: timecode frames between rows; ``fps``: rows a second
    (``timecode_rate // step``); ``first``: the first row's timecode as written."""

    names: tuple[str, ...]
    weights: np.ndarray
    rotation_names: tuple[str, ...]
    rotations: np.ndarray
    frames: np.ndarray
    timecode_rate: int
    step: int
    fps: int
    first: str


def _shown(cell: str) -> str:
    return repr(cell[:_SHOWN]) + ("…" if len(cell) > _SHOWN else "")


def _lines(data: bytes, source: str):
    """(line number, text) of each non-blank line, split from ``data`` without copying it whole;
    InputError for a line longer than ``MAX_LINE`` or not UTF-8."""
    start, number, end = 0, 0, len(data)
    while start < end:
        stop = data.find(b"\n", start, start + MAX_LINE + 2)
        if stop < 0:
            stop = end
        number += 1
        if stop - start > MAX_LINE + 1:
            raise InputError(f"{source}:{number}", f"a line longer than {MAX_LINE} bytes; not a Live Link Face CSV")
        raw = data[start:stop].rstrip(b"\r")
        start = stop + 1
        if number == 1 and raw.startswith(b"\xef\xbb\xbf"):
            raw = raw[3:]
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InputError(f"{source}:{number}", f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
        if text.strip():
            yield number, text


def parse_timecode(text: str, source: str) -> tuple[int, int, int, int, float]:
    """'13:13:04:31.652' → (13, 13, 4, 31, 0.652); InputError for anything else."""
    m = _TIMECODE.match(text.strip())
    if m is None or int(m[2]) > 59 or int(m[3]) > 59:
        raise InputError(source, f"timecode {_shown(text)} is not HH:MM:SS:FF.fff")
    return int(m[1]), int(m[2]), int(m[3]), int(m[4]), float(f"0.{m[5]}") if m[5] else 0.0


def _header(cells: list[str], source: str) -> tuple[list[int], list[int]]:
    """The columns of the weights and of the rotations; InputError naming the channel for an
    unknown, repeated or missing one."""
    if len(cells) < 2 or cells[0].strip() != TIMECODE or cells[1].strip() != COUNT:
        raise InputError(f"{source}:1", f"the header starts {_shown(','.join(cells[:2]))}, not "
                         f"'{TIMECODE},{COUNT}': not a Live Link Face CSV")
    seen: dict[str, int] = {}
    for column, cell in enumerate(cells):
        name = cell.strip()
        if name.casefold() in seen:
            raise InputError(source, f"column {name!r} is given twice (columns {seen[name.casefold()] + 1} and "
                             f"{column + 1})")
        seen[name.casefold()] = column
    weights = [c for c in range(2, len(cells)) if cells[c].strip().casefold() not in _ROTATION_KEYS]
    order_into([cells[c].strip() for c in weights], KNOWN_SETS["arkit52"], source)  # unknown or missing channels
    return weights, [c for c in range(2, len(cells)) if c not in weights]


def parse_take(data: bytes, source: str) -> Take:
    """A take's CSV (its bytes; ``source`` names it in messages) → ``Take``. InputError, one line
    naming the file and the row (``source:line``) or channel, for anything that is not a Live
    Link Face CSV as the module docstring describes."""
    if len(data) > MAX_CSV_BYTES:
        raise InputError(source, f"{len(data)} bytes, more than the {MAX_CSV_BYTES} a take's CSV may have")
    lines = _lines(data, source)
    first = next(lines, None)
    if first is None:
        raise InputError(source, "empty: no header row")
    header = first[1].split(",")
    weight_cols, rotation_cols = _header(header, source)
    width, numbers = len(header), len(header) - 2
    names = tuple(header[i].strip() for i in weight_cols)
    rotation_names = tuple(_ROTATION_KEYS[header[i].strip().casefold()] for i in rotation_cols)
    rows: list[list[float]] = []
    stamps: list[tuple[int, int, int, int, float]] = []
    first_text = ""
    for number, text in lines:
        where = f"{source}:{number}"
        cells = text.split(",")
        if cells[0].strip() == TIMECODE:
            raise InputError(where, "the header again inside the file (two takes joined?)")
        if len(cells) != width:
            raise InputError(where, f"{len(cells)} cells, the header names {width} columns")
        stamps.append(parse_timecode(cells[0], where))
        first_text = first_text or cells[0].strip()
        try:
            count = int(cells[1])
        except ValueError:
            raise InputError(where, f"{COUNT} {_shown(cells[1])} is not a whole number") from None
        if count != numbers:
            raise InputError(where, f"{COUNT} {count}, but the header names {numbers} numbers after it")
        row = []
        for column in range(2, width):
            try:
                value = float(cells[column])
            except ValueError:
                value = float("nan")
            if not np.isfinite(value):
                raise InputError(where, f"{header[column].strip()}: {_shown(cells[column])} is not a finite number")
            row.append(value)
        rows.append(row)
    if not rows:
        raise InputError(source, "no frames: the header and no rows")
    table = np.asarray(rows, np.float64)  # (T, width - 2)
    rate = 60 if max(s[3] for s in stamps) >= 30 else 30
    frames = np.array([((h * 60 + m) * 60 + s) * rate + f for h, m, s, f, _ in stamps], np.int64)
    step = _step(frames, rate, source)
    return Take(names, table[:, [c - 2 for c in weight_cols]].astype(np.float32), rotation_names,
                table[:, [c - 2 for c in rotation_cols]].astype(np.float32), frames, rate, step, rate // step,
                first_text)


def _step(frames: np.ndarray, rate: int, source: str) -> int:
    """The constant number of timecode frames between rows (k, dividing ``rate``); InputError
    naming the row (data rows count from line 2) where the timecode goes backwards or skips."""
    if len(frames) == 1:
        return 1
    gaps = np.diff(frames)
    step = int(gaps[0])
    bad = np.nonzero(gaps != step)[0] if step > 0 else np.array([0])
    if len(bad):
        i = int(bad[0])
        what = "goes backwards" if gaps[i] <= 0 else f"skips {int(gaps[i]) - step} timecode frame(s)"
        raise InputError(f"{source}:{i + 3}", f"the timecode {what} after line {i + 2} (rows "
                         f"{step} frame(s) apart at {rate} fps before)")
    if rate % step:
        raise InputError(source, f"rows {step} timecode frames apart at {rate} fps: no whole frame rate")
    return step


@dataclass(frozen=True)
class TakeFile:
    """What a take's file name says: ``slate``, ``take`` (its number), ``subject`` (the Live
    Link subject name), ``suffix`` ('' or '_cal', '_neutral', '_raw') and ``ext`` (csv, wav, mov)."""

    slate: str
    take: int
    subject: str
    suffix: str
    ext: str

    @property
    def sequence(self) -> str:
        return f"{self.slate}_{self.take}"


def take_file(name: str) -> TakeFile | None:
    """'MySlate_3_Timothys_iPhone.csv' → TakeFile('MySlate', 3, 'Timothys_iPhone', '', 'csv');
    None for a name not of that form."""
    m = _TAKE_FILE.match(name)
    if m is None:
        return None
    return TakeFile(m["slate"], int(m["take"]), m["subject"], (m["suffix"] or "").lower(), m["ext"].lower())


def mov_audio(data: bytes, source: str) -> tuple[np.ndarray, int]:
    """The audio track of a take's ``.mov`` (its bytes) → (N,) float32 mono samples, their rate.
    InputError for no PyAV, no audio track or an unreadable file; at most ``MAX_AUDIO_SECONDS``."""
    try:
        import av
    except ModuleNotFoundError:
        raise InputError(source, "the take's audio is in this .mov: reading it needs PyAV (pip install "
                         "'fxh[livelink]'), or put the audio beside it as a .wav of the same name",
                         "unreadable") from None
    try:
        with av.open(io.BytesIO(data), mode="r") as container:
            if not container.streams.audio:
                raise InputError(source, "no audio track in the .mov")
            stream = container.streams.audio[0]
            rate = int(stream.rate or 0)
            if rate < 1:
                raise InputError(source, f"audio track at {rate} Hz")
            mono = av.AudioResampler(format="flt", layout="mono", rate=rate)
            chunks, total = [], 0
            for frame in container.decode(stream):
                for out in mono.resample(frame):
                    chunk = out.to_ndarray().reshape(-1)
                    total += len(chunk)
                    if total > MAX_AUDIO_SECONDS * rate:
                        raise InputError(source, f"more than {MAX_AUDIO_SECONDS} s of audio")
                    chunks.append(chunk.astype(np.float32))
    except av.FFmpegError as exc:
        raise InputError(source, f"not a readable .mov ({exc})") from None
    if not chunks:
        raise InputError(source, "the .mov's audio track holds no samples")
    return np.concatenate(chunks), rate


def _first_lines(data: bytes) -> bytes:
    """``data`` up to its last complete line."""
    cut = data.rfind(b"\n")
    return data[:cut + 1] if cut >= 0 else b""


@register
class LiveLinkFace(Corpus):
    name = "livelink"
    layout = ("Live Link Face takes as the app writes them (<slate>_<take>_<subject>.csv, "
              "its .mov or a .wav of the same name)")
    source_fps = DEFAULT_FPS
    default_fps = DEFAULT_FPS
    emotions = None  # takes carry no emotion labels: every sample is neutral

    def classify(self, path: str) -> Entry | Unknown | None:
        base = path.rsplit("/", 1)[-1]
        tf = take_file(base)
        if tf is None:
            if base.lower().endswith(".csv") and base != FRAME_LOG:
                return Unknown("a CSV not named <slate>_<take>_<subject>.csv as Live Link Face names a take's")
            return None
        if tf.suffix in ("_neutral", "_raw") or (tf.suffix and tf.ext != "csv"):
            return None  # a calibrated take's other CSVs: the _cal.csv is its motion
        if not valid_subject_name(tf.subject):
            return Unknown(f"subject {tf.subject!r} is not usable ({SUBJECT_RULE})")
        if not valid_free_sequence_name(tf.sequence):
            return Unknown(f"slate and take {tf.sequence!r} is not usable ({SUBJECT_RULE})")
        return Entry(AUDIO if tf.ext == "wav" else OWN, tf.subject, tf.sequence, identity=Identity())

    def source_rate(self, sources: list[str]) -> int | None:
        """The rate most takes' CSVs below the given folders are at (from their first
        ``RATE_PEEK`` bytes); None where none can be read so (archives: ``source_fps``)."""
        rates: dict[int, int] = {}
        for src in sources:
            if not os.path.isdir(src):
                continue
            for rel, full, problem in walk_folder(src):
                entry = None if problem else self.classify(rel)
                if not isinstance(entry, Entry) or entry.kind != OWN or not rel.lower().endswith(".csv"):
                    continue
                if file_kind(full) is not None:
                    continue
                with open(full, "rb") as f:
                    head = _first_lines(f.read(RATE_PEEK))
                try:
                    fps = parse_take(head, rel).fps
                except InputError:
                    continue  # reported when the take is staged
                rates[fps] = rates.get(fps, 0) + 1
        return max(sorted(rates), key=lambda r: rates[r]) if rates else None

    def stage_own(self, entry: Entry, label: str, data: bytes, sink: Sink) -> None:
        """A take's CSV (its weights, at the take's rate) or its ``.mov`` (the take's audio); a bad
        one is reported as the take's motion or audio (the take is then skipped with its line)."""
        mov = label.lower().endswith(".mov")
        try:
            if mov:
                samples, rate = mov_audio(data, label)
                sink.stage_audio_array(entry, label, samples, rate)
            else:
                take = parse_take(data, label)
                sink.stage_motion(replace(entry, fps=take.fps), label, take.weights, take.names, REPRESENTATION)
        except InputError as exc:
            sink.problem(exc.source, exc.message, exc.reason, replace(entry, kind=AUDIO if mov else ARRAY))
