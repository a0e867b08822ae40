"""Any corpus, listed in a table: ``fxh-data prepare --from table LIST.csv -o DIR``.

A CSV file with a header row; one row per recording. Columns:

- ``subject``, ``sequence``: the recording's names (letters, digits, '_' and '-'; the sample key
  is ``<subject>_S_<sequence>``, or ``<subject>_<sentence id>`` for a BIWI-style name 01–40, e01–e40);
- ``frames``: a folder of per-frame meshes (``.obj``/``.ply``/``.vtk``, ordered by the last
  number in the file name, any consecutive run: 0-, 1- or N-based, ``fxh_data.corpora.numbering``), one
  ``.npy`` or ``.npz`` (T, V, 3) array (an ``.npz`` holds exactly one), or a point cache
  (``.pc2``, ``.mdd``);
- ``audio``: a wav or flac; ``template``: the subject's neutral mesh (rows of a subject name the same);
- ``fps``: the frames' rate (the dataset's rate is the one most rows have, or ``--source-fps``);
- optional ``emotion`` (a label; rows without one are neutral), ``intensity`` (an integer ≥ 0),
  ``sentence`` (an integer ≥ 1) and ``split`` (a split name such as train, val, test: the
  manifest's ``given`` preset);
- optional ``units`` (m, cm, mm or unitless), ``up`` and ``front`` (the raw axes from chin to
  forehead and the face looks along: +y, -z…): the subject's space, where ``--units``/``--up``/
  ``--front`` say it for the whole table. A subject has one space: rows that leave the cells empty
  take its first declaring row's; a row that declares another is reported, not read.

A row may give ``motion`` instead of ``frames`` (and no ``template``): a sequence of blendshape
weights or FLAME parameters, at the row's ``fps``; a table with a ``motion`` column needs no
``frames`` or ``template`` column. Its columns:

- ``motion``: a ``.npy`` (T, C) array whose column names are in ``channels``, or an ``.npz`` of
  named arrays: one (T,) array per channel name (weights), or DiffPoseTalk's ``exp`` (T, E) and
  ``pose`` (T, 3·joints) (FLAME; other arrays are not read);
- ``channels``: a ``.npy``'s channel names: a text file, one name per line, or a ``.json`` list;
- ``kind``: ``weights`` (the default) or ``flame``;
- ``channel_set``, weights: ``arkit52`` (the default: Apple's 52 names, any order and case, each
  weight in [0, 1]) or ``custom`` (the names as given, unbounded; the dataset's order is its first
  sample's);
- ``flame_version`` (``2020`` or ``2023``, required for flame) and ``pose``, flame: the joints kept,
  ``+``-separated in FLAME's order (default ``global+jaw``; ``none`` for no pose).

Channels are matched by name, never by position: a file in another order is reordered (and the
sample's ``source_order`` recorded); a name not in the set, a missing or repeated channel, an array
of the wrong width, a non-finite value or a weight outside the set's range is reported with the file
and the channel, and that row is not read.

Paths are relative to the table's folder. A row with a bad field, a missing file or a repeated
(subject, sequence) is reported with its line number; the other rows go on.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    AXIS_RULE,
    FRAME,
    LISTING,
    SUBJECT_RULE,
    TEMPLATE,
    UNIT_METRES,
    Corpus,
    Entry,
    Identity,
    ListingPart,
    Sink,
    Unknown,
    parse_axis,
    register,
    valid_free_sequence_name,
    valid_subject_name,
)
from fxh_data.dataset.shards import npy_header
from fxh_data.errors import InputError
from fxh_data.io.archive import file_kind
from fxh_data.io.mesh import read_mesh
from fxh_data.io.names import safe_text
from fxh_data.io.npz import MAX_ARRAYS, npy_view, npz_member, npz_members
from fxh_data.io.pointcache import POINT_CACHE_SUFFIXES, read_point_cache
from fxh_data.motion.channels import CUSTOM, KNOWN_SETS, WEIGHT_RANGE
from fxh_data.motion.representation import (
    FLAME_JOINTS,
    FLAME_KEPT_DEFAULT,
    FLAME_VERSIONS,
    Representation,
    flame_channels,
)

REQUIRED = ("subject", "sequence", "frames", "audio", "template", "fps")
MOTION_REQUIRED = ("subject", "sequence", "audio", "fps")  # what a table with a ``motion`` column needs
MOTION_COLUMNS = ("motion", "channels", "kind", "channel_set", "flame_version", "pose")
OPTIONAL = ("emotion", "intensity", "sentence", "split", "units", "up", "front") + MOTION_COLUMNS
KINDS = ("weights", "flame")  # a ``kind`` cell: weights of a channel set, FLAME parameters
CHANNEL_SETS = ("arkit52", CUSTOM)  # a ``channel_set`` cell
NO_POSE = "none"  # a ``pose`` cell keeping no joint
MAX_NAMES_BYTES = 1 << 20  # a channel names file
MAX_NAME = 256  # characters of one channel name
SPACE_COLUMNS = ("units", "up", "front")
MESH_SUFFIXES = (".obj", ".ply", ".vtk")
ARRAY_SUFFIXES = (".npy", ".npz")
_FRAME = re.compile(r"(?<!\d)(\d{1,9})\.(?:obj|ply|vtk)$", re.I)  # longer numbers are no frame number
_MAX_TABLE_BYTES = 64 * 2**20
_MAX_CELL = 4096  # characters: no path or name of a row is longer (Linux's PATH_MAX)
_SHOWN = 40  # characters of a bad cell that its message shows
_LISTED = 5  # bad column names a message lists
_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")
_PARSED_TABLES = 4  # tables whose parsed rows a process keeps (a run may list several, staged interleaved)
_PARSED: dict[tuple, _Parsed] = {}  # see _rows


@dataclass(frozen=True)
class Row:
    """One checked row: ``line`` (of the file), ``label`` ('LIST.csv:3', as messages name it),
    paths resolved against the table's folder."""

    line: int
    label: str
    folder: str  # the table's
    subject: str
    sequence: str
    frames: str
    audio: str
    template: str
    fps: int
    identity: Identity
    split: str
    space: tuple[tuple[str, str], ...] = ()  # the (column, cell) of each space column it fills, canonical
    # a motion row (``frames`` and ``template`` ''): its file, its channel names file ('' for none) and
    # the representation its cells declare (channels: the set's, or '' names to be read: see _representation)
    motion: str = ""
    channels: str = ""
    declared: tuple[tuple[str, str], ...] = ()  # (column, cell) of kind, channel_set, flame_version, pose

    def shown(self, path: str) -> str:
        """A path as messages name it: relative to the table's folder."""
        return safe_text(os.path.relpath(path, self.folder))

    def entry(self, kind: str) -> Entry:
        return Entry(kind, self.subject, self.sequence, identity=self.identity, split=self.split, fps=self.fps)


@dataclass(frozen=True)
class BadRow:
    """A row that cannot be read: its message, and the entry to report it against (None when
    its subject or sequence name is unusable: then it is no recording of the dataset)."""

    line: int
    label: str
    message: str
    reason: str
    entry: Entry | None


@dataclass
class _Parsed:
    """A table's header and CSV records, parsed once, and its rows as checked under each label
    that named it (a row's label is part of it)."""

    header: list[str]
    records: list[tuple[int, int, list[str]]]  # (first line, last line, cells) of each record after the header
    rows: dict[str, dict[int, Row | BadRow]] = field(default_factory=dict)  # label → line → row


def read_table(path: str, label: str) -> list[Row | BadRow]:
    """Every data row of the table, checked; InputError (one line) for a table that cannot be
    read at all (not UTF-8 CSV, a required column missing, an unknown column). Parsed once per
    process for as long as the file stays the same: every part of the table reads its row from here."""
    return list(_rows(path, label).values())


def _rows(path: str, label: str) -> dict[int, Row | BadRow]:
    """The table's rows by line, from ``_PARSED`` while the file's identity (device, inode, size,
    modification time) is the one they were parsed from."""
    if file_kind(path) is not None or os.path.getsize(path) > _MAX_TABLE_BYTES:
        raise InputError(label, f"not a regular file of at most {_MAX_TABLE_BYTES} bytes", "unreadable")
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    parsed = _PARSED.pop(key, None) or _parse_table(path, label)
    _PARSED[key] = parsed  # the most recently used last
    while len(_PARSED) > _PARSED_TABLES:
        del _PARSED[next(iter(_PARSED))]
    if label not in parsed.rows:
        folder = os.path.dirname(os.path.abspath(path))
        seen: dict[tuple[str, str], int] = {}
        spaces: dict[str, tuple[int, tuple]] = {}  # subject → (line, space) of its first row that declares one
        rows = {}
        for line, last, cells in parsed.records:
            row = _row(line, f"{label}:{line}", parsed.header, cells, folder, seen)
            if isinstance(row, Row) and row.space:
                first = spaces.setdefault(row.subject, (line, row.space))
                if first[1] != row.space:
                    row = BadRow(line, row.label, f"{row.subject} {row.sequence}: {_space_text(row.space)}, but line "
                                 f"{first[0]} gives {row.subject} {_space_text(first[1])}; a subject has one space; "
                                 "not read", "unreadable", row.entry(ARRAY))
            if isinstance(row, BadRow) and last > line:  # a quote left open takes the lines after it
                row = replace(row, message=f"{row.message} (the record runs from line {line} to line {last})")
            rows[line] = row
        parsed.rows[label] = rows
    return parsed.rows[label]


def _records(text: str, label: str) -> list[tuple[int, int, list[str]]]:
    """(first line, last line, cells) of each CSV record of ``text``, by the file's lines (a quoted
    newline continues a record on the next line). A cell longer than the csv module's own
    field limit is read whole here (the table's size bounds it) and refused by ``_row``."""
    limit = csv.field_size_limit(_MAX_TABLE_BYTES)
    records = []
    try:
        reader = csv.reader(io.StringIO(text, newline=""))
        while True:
            start = reader.line_num + 1
            try:
                cells = next(reader)
                records.append((start, reader.line_num, cells))
            except StopIteration:
                return records
            except csv.Error as exc:
                raise InputError(f"{label}:{start}", f"not a readable CSV record ({exc})", "unreadable") from None
    finally:
        csv.field_size_limit(limit)


def _parse_table(path: str, label: str) -> _Parsed:
    with open(path, "rb") as f:
        raw = f.read(_MAX_TABLE_BYTES + 1)
    if len(raw) > _MAX_TABLE_BYTES:  # grown since its size was checked
        raise InputError(label, f"not a regular file of at most {_MAX_TABLE_BYTES} bytes", "unreadable")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        if raw[:2] in _UTF16_BOMS:
            raise InputError(label, "UTF-16 text; a table is read as UTF-8 (save it so)", "unreadable") from None
        raise InputError(label, f"not UTF-8 text ({exc.reason} at byte {exc.start})", "unreadable") from None
    records = _records(text, label)
    if not records:
        raise InputError(label, "empty table: a header row names the columns", "unreadable")
    header = [h.strip() for h in records[0][2]]
    counts = Counter(header)
    required = MOTION_REQUIRED if "motion" in counts else REQUIRED
    missing = [c for c in required if c not in counts]
    unknown = [h for h in counts if h not in REQUIRED + OPTIONAL]
    repeated = sorted(h for h, n in counts.items() if n > 1)
    if missing or unknown or repeated:
        what = "; ".join(p for p in (f"missing column {', '.join(missing)}" if missing else "",
                                     f"unknown column {_listed(unknown)}" if unknown else "",
                                     f"repeated column {_listed(repeated)}" if repeated else "") if p)
        raise InputError(label, f"{what} (columns: {', '.join(required)}; optional {', '.join(OPTIONAL)})",
                         "unreadable")
    data = [(line, last, [c.strip() for c in cells]) for line, last, cells in records[1:]
            if any(c.strip() for c in cells)]  # not the blank lines
    return _Parsed(header, data)


def _listed(names: list[str]) -> str:
    """Column names as a message lists them: quoted, the first ``_LISTED`` of them."""
    shown = ", ".join(map(_quoted, names[:_LISTED]))
    return shown if len(names) <= _LISTED else f"{shown} and {len(names) - _LISTED} more"


def _quoted(text: str) -> str:
    """A cell as messages show it: quoted, its first ``_SHOWN`` characters, escaped once."""
    return f"'{safe_text(text[:_SHOWN])}'" + ("…" if len(text) > _SHOWN else "")


def _row(line: int, label: str, header: list[str], values: list[str], folder: str,
         seen: dict[tuple[str, str], int]) -> Row | BadRow:
    cells = dict(zip(header, values, strict=False))  # a row of the wrong width is reported below
    subject, sequence = cells.get("subject", ""), cells.get("sequence", "")
    if not valid_subject_name(subject):
        return BadRow(line, label, f"subject {_quoted(subject)} is not usable ({SUBJECT_RULE})", "unknown_name", None)
    if not valid_free_sequence_name(sequence):
        return BadRow(line, label, f"sequence {_quoted(sequence)} is not usable ({SUBJECT_RULE})", "unknown_name",
                      None)
    entry = Entry(ARRAY, subject, sequence)

    def bad(message: str, reason: str = "unreadable") -> BadRow:
        return BadRow(line, label, message, reason, entry)

    if (subject, sequence) in seen:
        return BadRow(line, label, f"{subject} {sequence} again (first on line {seen[subject, sequence]}); not read",
                      "duplicate", None)
    seen[subject, sequence] = line
    long = next((i for i, v in enumerate(values) if len(v) > _MAX_CELL), None)
    if long is not None:
        column = header[long] if long < len(header) else f"cell {long + 1}"
        return bad(f"{column}: a cell of {len(values[long])} characters, more than the {_MAX_CELL} a cell may have")
    if len(values) != len(header):
        return bad(f"{len(values)} cells, the header names {len(header)} columns")
    motion = cells.get("motion", "")
    if motion and (cells.get("frames") or cells.get("template")):
        given = " and ".join(c for c in ("frames", "template") if cells.get(c))
        return bad(f"motion and {given}: a row gives frames and a template, or a motion of weights or parameters")
    if not motion:
        described = [c for c in MOTION_COLUMNS if cells.get(c)]
        if described:
            return bad(f"{', '.join(described)} without motion: they describe a row's motion file")
    empty = [c for c in (MOTION_REQUIRED + ("motion",) if motion or "frames" not in cells else REQUIRED)
             if not cells.get(c)]
    if empty:
        return bad(f"empty {', '.join(empty)}")
    nul = [c for c in ("frames", "audio", "template", "motion", "channels") if "\0" in cells.get(c, "")]
    if nul:
        return bad(f"{nul[0]} {_quoted(cells[nul[0]])}: a path cannot hold a NUL character")
    declared = _declared(cells) if motion else ()
    if isinstance(declared, str):
        return bad(declared)
    numbers: dict[str, int | None] = {}
    for name, least in (("fps", 1), ("intensity", 0), ("sentence", 1)):
        text = cells.get(name, "")
        if not text:
            numbers[name] = None
            continue
        if not re.fullmatch(r"\d{1,9}", text) or int(text) < least:
            return bad(f"{name} {_quoted(text)} is not an integer ≥ {least}")
        numbers[name] = int(text)
    for name in ("emotion", "split"):
        if cells.get(name) and not valid_free_sequence_name(cells[name]):
            return bad(f"{name} {_quoted(cells[name])} is not usable ({SUBJECT_RULE})")
    if cells.get("units") and cells["units"] not in UNIT_METRES:
        return bad(f"units {_quoted(cells['units'])} is not one of {', '.join(UNIT_METRES)}")
    for name in ("up", "front"):
        if cells.get(name) and parse_axis(cells[name]) is None:
            return bad(f"{name} {_quoted(cells[name])} is not {AXIS_RULE}")
    space = tuple((c, parse_axis(cells[c]) if c != "units" else cells[c]) for c in SPACE_COLUMNS if cells.get(c))
    identity = Identity(numbers["sentence"], cells.get("emotion") or None, numbers["intensity"])
    paths = {c: os.path.join(folder, cells[c]) if cells.get(c) else ""
             for c in ("frames", "audio", "template", "motion", "channels")}
    return Row(line, label, folder, subject, sequence, paths["frames"], paths["audio"], paths["template"],
               numbers["fps"], identity, cells.get("split", ""), space, paths["motion"], paths["channels"],
               declared)


def _declared(cells: dict[str, str]) -> tuple[tuple[str, str], ...] | str:
    """A motion row's kind, channel_set, flame_version and pose cells, checked (defaults filled
    in: weights of arkit52; flame's pose global+jaw), as (column, value); a message for a bad one."""
    kind = cells.get("kind") or KINDS[0]
    if kind not in KINDS:
        return f"kind {_quoted(kind)} is not one of {', '.join(KINDS)}"
    if kind == "weights":
        extra = [c for c in ("flame_version", "pose") if cells.get(c)]
        if extra:
            return f"{', '.join(extra)}: only a flame motion has them"
        channel_set = cells.get("channel_set") or CHANNEL_SETS[0]
        if channel_set not in CHANNEL_SETS:
            return f"channel_set {_quoted(channel_set)} is not one of {', '.join(CHANNEL_SETS)}"
        return (("kind", kind), ("channel_set", channel_set))
    if cells.get("channel_set"):
        return "channel_set: a flame motion's channels are FLAME's (exp_000…, then each kept joint's rx, ry, rz)"
    version = cells.get("flame_version", "")
    if version not in FLAME_VERSIONS:
        return f"flame_version {_quoted(version)} is not one of {', '.join(FLAME_VERSIONS)}"
    pose = cells.get("pose") or "+".join(FLAME_KEPT_DEFAULT)
    joints = () if pose == NO_POSE else tuple(pose.split("+"))
    if any(j not in FLAME_JOINTS for j in joints) or list(joints) != sorted(joints, key=FLAME_JOINTS.index) \
            or len(set(joints)) != len(joints):
        return (f"pose {_quoted(pose)} is not FLAME joints '+'-separated in the order {'+'.join(FLAME_JOINTS)} "
                f"(or {NO_POSE})")
    return (("kind", kind), ("flame_version", version), ("pose", "+".join(joints) or NO_POSE))


def _space_text(space: tuple[tuple[str, str], ...]) -> str:
    """A row's declared space as messages show it: 'units cm, up Y'."""
    return ", ".join(f"{c} {v}" for c, v in space)


def _frame_files(folder: str) -> tuple[list[str], list[str]]:
    """A frames folder's mesh files and the other files in it, sorted; none where it cannot be listed."""
    try:
        names = sorted(n for n in os.listdir(folder) if os.path.isfile(os.path.join(folder, n)))
    except OSError:
        return [], []
    meshes = [n for n in names if n.lower().endswith(MESH_SUFFIXES)]
    return meshes, [n for n in names if n not in meshes]


def _reads(row: Row) -> list[str]:
    """The files a row reads that exist now (their size and time stamp are its task's identity)."""
    if row.motion:
        files = [row.motion] + ([row.channels] if row.channels else [])
    elif os.path.isdir(row.frames):
        files = [os.path.join(row.frames, n) for n in _frame_files(row.frames)[0]]
    else:
        files = [row.frames]
    return [p for p in files + [row.audio] if file_kind(p) is None]


def _array_npy(data: bytes, source: str) -> bytes | bytearray:
    """A frames file as ``.npy`` bytes: an ``.npy`` as is, an ``.npz``'s one member (read with an
    ``.npy``'s bounds: ``fxh_data.io.npz``), a point cache's frames. The stager checks the ``.npy``."""
    name = source.lower()
    if name.endswith(".npz"):
        return npz_member(data, source)
    if not name.endswith(POINT_CACHE_SUFFIXES):
        return data
    arr = np.ascontiguousarray(read_point_cache(data, source))
    return npy_header(arr.dtype, arr.shape) + arr.tobytes()


MOTION_SUFFIXES = (".npy", ".npz")


def _channel_names(row: Row, sink: Sink) -> tuple[str, ...]:
    """The names in a row's channels file: one per line (blank lines aside), or a ``.json`` list
    of strings; InputError naming the file for anything else (too large, not UTF-8, an empty or
    overlong name, a control character, more names than an .npz may hold arrays)."""
    label = f"{row.label}: channels {row.shown(row.channels)}"
    kind = file_kind(row.channels)
    if kind is not None:
        raise InputError(label, kind, "missing_scan" if kind == "no such file or folder" else "unreadable")
    if os.path.getsize(row.channels) > MAX_NAMES_BYTES:
        raise InputError(label, f"more than the {MAX_NAMES_BYTES} bytes a channel names file may have", "too_large")
    data = sink.read_input(row.channels, label)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(label, f"not UTF-8 text ({exc.reason} at byte {exc.start})", "unreadable") from None
    if row.channels.lower().endswith(".json"):
        try:
            names = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(label, f"not valid JSON ({exc})", "unreadable") from None
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError(label, "not a JSON list of channel names (strings)", "unreadable")
        names = [n.strip() for n in names]
    else:
        names = [n.strip() for n in text.splitlines() if n.strip()]
    if not names or len(names) > MAX_ARRAYS:
        raise InputError(label, f"{len(names)} channel names; a motion has 1 to {MAX_ARRAYS}", "unreadable")
    return _checked_names(names, label)


def _checked_names(names: list[str], label: str) -> tuple[str, ...]:
    """Channel names as a file gives them, each checked: InputError naming ``label`` for an empty
    or overlong name or one holding a control character (names go into the manifest as they are)."""
    for i, name in enumerate(names):
        if not name or len(name) > MAX_NAME or not name.isprintable():
            raise InputError(label, f"channel name {i + 1} {_quoted(name)} is empty, longer than {MAX_NAME} "
                             "characters or holds a control character", "unreadable")
    return tuple(names)


def _arrays(data: bytes, label: str) -> dict[str, np.ndarray]:
    """An ``.npz``'s arrays by name, each read with an ``.npy``'s bounds (``fxh_data.io.npz``)."""
    return {name: npy_view(npy, f"{label}[{name}]") for name, npy in npz_members(data, label).items()}


def _weights_npz(data: bytes, label: str) -> tuple[np.ndarray, tuple[str, ...]]:
    """An ``.npz`` of one (T,) array of weights per channel name → (T, C) and the names, in the
    file's order."""
    arrays = _arrays(data, label)
    if not arrays:
        raise InputError(label, "an .npz of no arrays; a weights motion holds one (T,) array per channel", "unreadable")
    lengths = {name: a.shape for name, a in arrays.items()}
    first = next(iter(arrays))
    for name, shape in lengths.items():
        if len(shape) != 1 or shape != lengths[first]:
            raise InputError(label, f"channel {name!r}: array {shape}, expected ({lengths[first][0]},) as "
                             f"{first!r} and every channel: one weight per frame", "unreadable")
    return np.stack(list(arrays.values()), axis=1), _checked_names(list(arrays), label)


def _flame_npz(data: bytes, label: str, pose: str) -> tuple[np.ndarray, tuple[str, ...]]:
    """DiffPoseTalk's ``.npz``: ``exp`` (T, E) and ``pose`` (T, 3·joints) → (T, E + 3·joints) and
    FLAME's channel names (``flame_channels``). InputError naming the array for a missing one or
    one of the wrong shape."""
    joints = () if pose == NO_POSE else tuple(pose.split("+"))
    arrays = _arrays(data, label)
    for name in ("exp",) + (("pose",) if joints else ()):
        if name not in arrays:
            raise InputError(label, f"no array {name!r} (a FLAME motion holds exp (T, E) and pose (T, "
                             f"{3 * len(joints)}))", "unreadable")
    exp = arrays["exp"]
    if exp.ndim != 2 or len(exp) == 0:
        raise InputError(label, f"array 'exp' {exp.shape}, expected (T, E)", "unreadable")
    parts = [exp]
    if joints:
        p = arrays["pose"]
        if p.shape != (len(exp), 3 * len(joints)):
            raise InputError(label, f"array 'pose' {p.shape}: pose {pose} keeps {3 * len(joints)} numbers per frame "
                             f"of the {len(exp)} frames of exp, expected ({len(exp)}, {3 * len(joints)})",
                             "unreadable")
        parts.append(p)
    return np.concatenate(parts, axis=1), flame_channels(exp.shape[1], joints)


def _representation(declared: dict[str, str], names: tuple[str, ...]) -> Representation:
    """What a motion row declares: ARKit-52 weights in [0, 1], a custom set of ``names`` (in their
    order: the dataset's is its first sample's), or FLAME parameters of the version and joints
    declared with as many expression coefficients as ``names`` holds ``exp_`` names."""
    if declared["kind"] == "flame":
        joints = () if declared["pose"] == NO_POSE else tuple(declared["pose"].split("+"))
        exp = sum(1 for n in names if n.casefold().startswith("exp_"))
        return Representation.flame(declared["flame_version"], exp, joints)
    if declared["channel_set"] == CUSTOM:
        return Representation.weights_of(names, CUSTOM, None)
    known = KNOWN_SETS[declared["channel_set"]]
    return Representation.weights_of(known.names, known.name, WEIGHT_RANGE)


@register
class Table(Corpus):
    name = "table"
    layout = ("a CSV table, one row per recording: subject, sequence, frames (mesh folder, .npy/.npz, .pc2/.mdd), "
              "audio, template, fps[, emotion, intensity, sentence, split, units, up, front]; or motion (.npy with "
              "channels, .npz) instead of frames and template[, kind weights|flame, channel_set arkit52|custom, "
              "flame_version, pose]")
    listing_files = {"table": "LIST.csv"}
    emotions = None  # the labels the rows give

    def classify(self, path: str) -> Entry | Unknown | None:
        return Entry(LISTING, "", role="table") if path.lower().endswith(".csv") else None

    def source_rate(self, sources: list[str]) -> int | None:
        """The rate most rows of the tables have (the lowest of equally common ones)."""
        counts = Counter()
        for src in sources:
            if os.path.isfile(src) and src.lower().endswith(".csv"):
                try:
                    counts.update(r.fps for r in read_table(src, src) if isinstance(r, Row))
                except InputError:
                    continue  # reported when the table is staged
        return min(counts, key=lambda fps: (-counts[fps], fps)) if counts else None

    def declared_spaces(self, sources: list[str]) -> dict[str, dict[str, str]]:
        """Each subject's space as its rows declare it (the first row that declares one; the rows
        that declare another are not read)."""
        out: dict[str, dict[str, str]] = {}
        for src in sources:
            if os.path.isfile(src) and src.lower().endswith(".csv"):
                try:
                    rows = read_table(src, src)
                except InputError:
                    continue  # reported when the table is staged
                for r in rows:
                    if isinstance(r, Row) and r.space:
                        out.setdefault(r.subject, dict(r.space))
        return out

    def listing_parts(self, files: dict[str, tuple[str, str]]) -> list[ListingPart]:
        """One part per row; one per subject's template (named by the first row that gives it)."""
        path, label = files["table"]
        parts, templates = [], {}
        for row in read_table(path, label):
            if isinstance(row, BadRow):
                parts.append(ListingPart(f"row:{row.line}", 0))
                continue
            reads = _reads(row)
            parts.append(ListingPart(f"row:{row.line}", sum(os.path.getsize(p) for p in reads),
                                     tuple((p, f"{row.label}: {row.shown(p)}") for p in reads)))
            if row.template and (row.subject, row.template) not in templates:
                templates[row.subject, row.template] = row.line
                exists = file_kind(row.template) is None
                parts.append(ListingPart(f"template:{row.line}", os.path.getsize(row.template) if exists else 0,
                                         ((row.template, f"{row.label}: {row.shown(row.template)}"),) if exists
                                         else ()))
        return parts

    def stage_listing(self, part: str, files: dict[str, tuple[str, str]], sink: Sink) -> None:
        kind, line = part.split(":")
        path, label = files["table"]
        row = _rows(path, label).get(int(line))
        if row is None:  # the table was changed after the run planned its parts
            raise InputError(label, f"changed while it was read: line {line} starts no row now; run again",
                             "unreadable")
        if isinstance(row, BadRow):
            sink.problem(row.label, row.message, row.reason, row.entry)
        elif kind == "template":
            self._stage_one(sink, row.entry(TEMPLATE), f"{row.label}: template {row.shown(row.template)}", row.template,
                            "missing_template",
                            lambda label, data: sink.stage_file(row.entry(TEMPLATE), label, data))
        else:
            if row.motion:
                self._stage_motion(row, sink)
            else:
                self._stage_frames(row, sink)
            self._stage_one(sink, row.entry(AUDIO), f"{row.label}: audio {row.shown(row.audio)}", row.audio,
                            "missing_audio",
                            lambda label, data: sink.stage_file(row.entry(AUDIO), label, data))

    @staticmethod
    def _stage_one(sink: Sink, entry: Entry, label: str, path: str, missing: str, stage) -> None:
        """Read one file of a row (``label`` names it) and stage it; a missing file is reason ``missing``."""
        kind = file_kind(path)
        try:
            if kind is not None:
                raise InputError(label, kind, missing if kind == "no such file or folder" else "unreadable")
            stage(label, sink.read_input(path, label))
        except InputError as exc:
            sink.problem(exc.source, exc.message, exc.reason, entry)

    def _stage_motion(self, row: Row, sink: Sink) -> None:
        """A motion row's file (and channel names file), read and staged through ``Sink.stage_motion``."""
        label = f"{row.label}: motion {row.shown(row.motion)}"
        entry = row.entry(ARRAY)
        declared = dict(row.declared)
        try:
            kind = file_kind(row.motion)
            if kind is not None:
                raise InputError(label, kind, "missing_scan" if kind == "no such file or folder" else "unreadable")
            suffix = os.path.splitext(row.motion)[1].lower()
            if suffix not in MOTION_SUFFIXES:
                raise InputError(label, f"a motion is a {' or '.join(MOTION_SUFFIXES)} file", "unreadable")
            if (suffix == ".npy") != bool(row.channels):
                raise InputError(label, "an .npy motion names its channels in the row's channels file" if
                                 suffix == ".npy" else "an .npz motion's channels are its array names: give no "
                                 "channels file", "unreadable")
            data = sink.read_input(row.motion, label)
            if suffix == ".npy":
                motion = npy_view(data, label)
                names = _channel_names(row, sink)
            elif declared["kind"] == "flame":
                motion, names = _flame_npz(data, label, declared["pose"])
            else:
                motion, names = _weights_npz(data, label)
            sink.stage_motion(entry, label, motion, names, _representation(declared, names))
        except InputError as exc:
            sink.problem(exc.source, exc.message, exc.reason, entry)

    def _stage_frames(self, row: Row, sink: Sink) -> None:
        label = f"{row.label}: frames {row.shown(row.frames)}"
        if not os.path.isdir(row.frames):
            suffixes = ARRAY_SUFFIXES + POINT_CACHE_SUFFIXES
            if file_kind(row.frames) is None and not row.frames.lower().endswith(suffixes):
                sink.problem(label, f"frames are a folder of meshes or a {', '.join(suffixes)} file", "unreadable",
                             row.entry(ARRAY))
                return
            self._stage_one(sink, row.entry(ARRAY), label, row.frames, "missing_scan",
                            lambda lb, data: sink.stage_file(row.entry(ARRAY), lb, _array_npy(data, lb)))
            return
        meshes, others = _frame_files(row.frames)
        for name in others:
            sink.ignore(f"{label}/{safe_text(name)}")
        frames: dict[int, tuple[str, bytes]] = {}
        entry = row.entry(FRAME)
        try:
            for name in meshes:
                source = f"{label}/{safe_text(name)}"
                m = _FRAME.search(name)
                if m is None:
                    raise InputError(source, "mesh file name has no frame number", "unknown_name")
                if int(m[1]) in frames:
                    raise InputError(source, f"frame {int(m[1])} appears twice in the sequence", "unreadable")
                frames[int(m[1])] = (source, sink.read_input(os.path.join(row.frames, name), source))
            sink.stage_frames(entry, label, frames, "frames")
        except InputError as exc:
            sink.problem(exc.source, exc.message, exc.reason, entry)

    def decode_frame(self, data: bytes, source: str) -> np.ndarray:
        verts, _ = read_mesh(data, source, faces=False)
        return verts.astype(np.float32)
