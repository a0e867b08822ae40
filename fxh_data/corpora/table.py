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

Paths are relative to the table's folder. A row with a bad field, a missing file or a repeated
(subject, sequence) is reported with its line number; the other rows go on.
"""

from __future__ import annotations

import csv
import io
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
from fxh_data.io.npz import npz_member
from fxh_data.io.pointcache import POINT_CACHE_SUFFIXES, read_point_cache

REQUIRED = ("subject", "sequence", "frames", "audio", "template", "fps")
OPTIONAL = ("emotion", "intensity", "sentence", "split", "units", "up", "front")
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
    missing = [c for c in REQUIRED if c not in counts]
    unknown = [h for h in counts if h not in REQUIRED + OPTIONAL]
    repeated = sorted(h for h, n in counts.items() if n > 1)
    if missing or unknown or repeated:
        what = "; ".join(p for p in (f"missing column {', '.join(missing)}" if missing else "",
                                     f"unknown column {_listed(unknown)}" if unknown else "",
                                     f"repeated column {_listed(repeated)}" if repeated else "") if p)
        raise InputError(label, f"{what} (columns: {', '.join(REQUIRED)}; optional {', '.join(OPTIONAL)})",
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
    empty = [c for c in REQUIRED if not cells[c]]
    if empty:
        return bad(f"empty {', '.join(empty)}")
    nul = [c for c in ("frames", "audio", "template") if "\0" in cells[c]]
    if nul:
        return bad(f"{nul[0]} {_quoted(cells[nul[0]])}: a path cannot hold a NUL character")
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
    paths = {c: os.path.join(folder, cells[c]) for c in ("frames", "audio", "template")}
    return Row(line, label, folder, subject, sequence, paths["frames"], paths["audio"], paths["template"],
               numbers["fps"], identity, cells.get("split", ""), space)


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
    if os.path.isdir(row.frames):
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


@register
class Table(Corpus):
    name = "table"
    layout = ("a CSV table, one row per recording: subject, sequence, frames (mesh folder, .npy/.npz, .pc2/.mdd), "
              "audio, template, fps[, emotion, intensity, sentence, split, units, up, front]")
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
            if (row.subject, row.template) not in templates:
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
