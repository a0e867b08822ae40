"""Order-exact mesh IO: ``.obj``, ``.ply`` (ASCII and binary) and legacy ``.vtk`` polydata, read here.

Every reader returns the vertices exactly as stored, in file order, with nothing merged or
dropped: (V, 3) float64 in the file's units, and the triangles (F, 3) int64 (polygons fan-
triangulated) or None for point-only files.

OBJ is parsed here rather than with trimesh because trimesh drops unreferenced vertices and may
reorder them when ``vt``/``vn`` are present (docs/facts.md §1), which would break the BIWI topology;
PLY because trimesh is ~10× slower on real-size frames (benchmarks/bench_mesh.py). The text is
parsed in bulk with numpy; numbers read exactly as Python's ``float``/``int`` read them.
"""

from __future__ import annotations

import io
import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fxh_data.errors import InputError
from fxh_data.io.atomic import write_bytes

MESH_SUFFIXES = (".obj", ".ply", ".vtk")


def _whitespace(buf: np.ndarray) -> np.ndarray:
    """Where ``buf`` (uint8) holds a byte ``bytes.split()`` splits at: space, \\t \\n \\v \\f \\r (9–13)."""
    return (buf == 0x20) | ((buf - np.uint8(9)) <= 4)


class _Lines:
    """The lines of a text buffer, found once: ``starts``/``ends`` (int64 byte offsets, ``ends``
    excluding the line break) of every line, in file order. A line ends at ``\n``, ``\r\n`` or a
    bare ``\r`` (classic Mac OS files); a UTF-8 byte-order mark before the first line is no text."""

    def __init__(self, data: bytes) -> None:
        data = data.removeprefix(UTF8_BOM)
        if b"\r" in data:  # one copy, then every line break is one \n
            data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
        self.data = data
        self.buf = np.frombuffer(data, np.uint8)
        newlines = np.flatnonzero(self.buf == 0x0A)
        self.starts = np.concatenate([[0], newlines + 1])
        self.ends = np.append(newlines, len(data))

    def keyword(self, letter: bytes) -> np.ndarray:
        """Indices of the lines that begin with ``letter`` then a space or tab (``v``, not ``vt``)."""
        starts = self.starts[self.starts + 1 < len(self.buf)]  # a line of one byte is no keyword line
        second = self.buf[starts + 1]
        return np.flatnonzero((self.buf[starts] == letter[0]) & ((second == 0x20) | (second == 0x09)))

    def joined(self, lines: np.ndarray) -> bytes:
        """The ``lines`` joined by ``\n``. Lines of one kind usually stand together: this copies a
        few runs, not one slice a line."""
        runs = np.split(lines, np.flatnonzero(np.diff(lines) != 1) + 1)
        return b"\n".join(self.data[self.starts[run[0]]:self.ends[run[-1]]] for run in runs)


UTF8_BOM = b"\xef\xbb\xbf"  # what Windows editors put before UTF-8 text


def _obj_vertices(text: bytes, line_numbers: np.ndarray, source: str) -> np.ndarray:
    """(V, 3) float64 from ``v`` lines (``text``, one a line, each starting ``v``): the first three
    numbers of each (``v x y z [w | r g b]``), parsed as Python's ``float`` does."""
    n = len(line_numbers)
    tokens = text.split()
    m = len(text[:text.find(b"\n")].split()) if n > 1 else len(tokens)  # tokens on the first line
    # Every line m tokens: then the n 'v' tokens (one opens each line) stand exactly every m-th (for
    # m = 4 every other token is parsed, and a 'v' among them fails).
    if m >= 4 and len(tokens) == m * n and tokens[::m].count(b"v") == n and (m == 4 or tokens.count(b"v") == n):
        try:
            if m == 4:  # 'v x y z': the numbers are all tokens but the 'v's
                del tokens[::4]
                return np.array(tokens, np.float64).reshape(n, 3)
            return np.array([tokens[1::m], tokens[2::m], tokens[3::m]], np.float64).T.copy()
        except ValueError:
            pass  # the line at fault is named below
    verts = np.empty((n, 3))
    for i, line in enumerate(text.split(b"\n")):
        words = line.split()[1:4]
        if len(words) < 3:
            raise InputError(source, f"line {line_numbers[i]}: a 'v' line has fewer than 3 coordinates", "unreadable")
        try:
            verts[i] = np.array(words, np.float64)
        except ValueError:
            raise InputError(source, f"line {line_numbers[i]}: malformed 'v' line", "unreadable") from None
    return verts


_INT_DIGITS = 18  # decimal digits a number may have to be added up in int64 (10**18 < 2**63)
_CHUNK = 1 << 18  # numbers parsed at once


def _tokens(buf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Byte offsets (int64) where each whitespace-separated token of ``buf`` starts and ends."""
    edges = np.diff((~_whitespace(buf)).view(np.int8), prepend=np.int8(0), append=np.int8(0))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def _text(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> list[bytes]:
    return [buf[s:e].tobytes() for s, e in zip(starts, ends, strict=True)]


def _ints(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The integers written in ``buf[starts[i]:ends[i]]`` (each non-empty), int64, as Python's
    ``int`` reads them; ValueError or OverflowError where one is no int64. _CHUNK at a time: the
    (width, numbers) temporaries stay a few MB whatever the file's size."""
    if len(starts) > _CHUNK:
        return np.concatenate([_ints(buf, starts[i:i + _CHUNK], ends[i:i + _CHUNK])
                               for i in range(0, len(starts), _CHUNK)])
    width = int((ends - starts).max(initial=0))
    signed = (buf[starts] == 0x2D) | (buf[starts] == 0x2B)
    if width <= _INT_DIGITS and not (signed & (ends - starts == 1)).any():
        at = ends - width + np.arange(width)[:, None]  # (width, tokens), right-aligned: last digits in the last row
        digits = buf[np.maximum(at, 0)] - np.uint8(0x30)
        digits[at < starts + signed] = 0
        if not (digits > 9).any():
            value = np.zeros(len(starts), np.int64)
            for col in range(width):
                value = value * 10 + digits[col]
            return np.where(buf[starts] == 0x2D, -value, value)
    # Too long to add up in int64, or other than [+-]digits ('1_0', '+'): each as int() reads it.
    return np.array(_text(buf, starts, ends), np.int64)


def _obj_faces(text: bytes, line_numbers: np.ndarray, defined: np.ndarray, n_vertices: int,
               source: str) -> np.ndarray:
    """(F, 3) int64 0-based triangles from ``f`` lines (``text``, one a line, each starting ``f``):
    each polygon's vertex indices (the number before a token's first ``/``; negative ones count
    back from the last of the ``defined[i]`` vertices read before ``f`` line i, as OBJ defines
    them) fan-triangulated; a line of fewer than 3 vertices makes none."""
    buf = np.frombuffer(text, np.uint8)
    starts, ends = _tokens(buf)
    marker = (starts == 0) | (buf[starts - 1] == 0x0A)  # the 'f' that opens each line
    line = np.cumsum(marker)[~marker] - 1  # the line of each vertex token
    starts, ends = starts[~marker], ends[~marker]
    slashes = np.append(np.flatnonzero(buf == 0x2F), len(buf))
    field_ends = np.minimum(slashes[np.searchsorted(slashes, starts)], ends)  # up to the first '/'
    empty = np.flatnonzero(field_ends == starts)
    if len(empty):
        raise InputError(source, f"line {line_numbers[line[empty[0]]]}: malformed 'f' line (a vertex token without "
                         "its vertex index)", "unreadable")
    try:
        index = _ints(buf, starts, field_ends)
    except (ValueError, OverflowError):  # OverflowError: an index past int64
        for i, (s, e) in enumerate(zip(starts, field_ends, strict=True)):
            try:
                np.array([text[s:e]], np.int64)
            except (ValueError, OverflowError):
                raise InputError(source, f"line {line_numbers[line[i]]}: malformed 'f' line", "unreadable") from None
        raise
    counts = np.bincount(line, minlength=len(line_numbers))
    index = np.where(index > 0, index - 1, index + defined[line])
    bad = np.flatnonzero((counts[line] >= 3) & ((index < 0) | (index >= n_vertices)))
    if len(bad):
        raise InputError(source, f"line {line_numbers[line[bad[0]]]}: a face refers to a vertex that does not exist",
                         "unreadable")
    return _fan(index, counts)


def _in_range(faces: np.ndarray, n_vertices: int, source: str) -> np.ndarray:
    """``faces`` (F, 3) int64, once every index is known to name one of the ``n_vertices``."""
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise InputError(source, "a face refers to a vertex that does not exist", "unreadable")
    return faces


def _fan(index: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Polygons given as their vertex indices back to back (``counts`` each) as (F, 3) int64
    triangles ``(p0, pk, pk+1)``, polygon by polygon; polygons of fewer than 3 make none."""
    if len(counts) and (counts == counts[0]).all() and counts[0] >= 3:  # every polygon k vertices: in bulk
        polys = index.reshape(len(counts), counts[0])
        if counts[0] == 3:
            return polys
        tris = [polys[:, [0, k, k + 1]] for k in range(1, counts[0] - 1)]
        return np.stack(tris, axis=1).reshape(-1, 3).astype(np.int64, copy=False)
    firsts = np.cumsum(counts) - counts
    per = np.maximum(counts - 2, 0)
    poly = np.repeat(np.arange(len(counts)), per)
    k = np.arange(len(poly)) - np.repeat(np.cumsum(per) - per, per) + 1
    base = firsts[poly]
    return np.stack([index[base], index[base + k], index[base + k + 1]], axis=1).astype(np.int64, copy=False)


def read_obj(data: bytes, source: str, faces: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Every ``v`` line in file order (referenced or not) and the ``f`` lines' vertex indices
    (``v``, ``v/vt``, ``v//vn``, ``v/vt/vn``; negative indices count back from the last ``v`` line
    above the face: a file of several objects each indexed relatively reads as written). Without
    ``faces`` the ``f`` lines are not read (a frame of a known topology): (V, 3), None."""
    lines = _Lines(bytes(data))
    v_lines = lines.keyword(b"v")
    if not len(v_lines):
        raise InputError(source, "no 'v' lines: not an OBJ mesh", "unreadable")
    verts = _obj_vertices(lines.joined(v_lines), v_lines + 1, source)
    f_lines = lines.keyword(b"f") if faces else ()
    if not len(f_lines):
        return verts, None
    defined = np.searchsorted(v_lines, f_lines)  # the 'v' lines above each 'f' line
    return verts, _obj_faces(lines.joined(f_lines), f_lines + 1, defined, len(verts), source)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass(frozen=True)
class _PlyProperty:
    name: str
    type: str  # a numpy type code of _PLY_TYPES (the list's items for a list)
    count_type: str | None = None  # a list's count type, None for a scalar


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    properties: tuple[_PlyProperty, ...]


def _ply_header(data: bytes, source: str) -> tuple[str, list[_PlyElement], int]:
    """A PLY header: the format's byte order ('' for ASCII), its elements, and where the body
    begins; every declared row count checked against the bytes that follow (a row takes at
    least one byte, so a count past that is a lie, never allocated for)."""
    end = data.find(b"\nend_header") + 1  # the line, not a comment naming it (0: none)
    newline = data.find(b"\n", end)
    if not data.startswith(b"ply") or end == 0 or newline < 0:
        raise InputError(source, "unreadable PLY: no 'ply' ... 'end_header' header", "unreadable")
    order, elements, props = None, [], []
    for number, raw in enumerate(data[:end].split(b"\n")[1:], start=2):
        words = raw.decode("latin-1").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                order = _PLY_FORMATS[words[1]]
            elif words[0] == "element":
                props = []
                elements.append(_PlyElement(words[1], int(words[2]), props))  # props filled as they come
                if len(words) != 3 or not words[2].isdigit():
                    raise ValueError
            elif words[0] == "property" and words[1] == "list" and elements:
                props.append(_PlyProperty(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]]))
            elif words[0] == "property" and elements:
                props.append(_PlyProperty(words[2], _PLY_TYPES[words[1]]))
            else:
                raise ValueError
        except (ValueError, IndexError, KeyError):
            raise InputError(source, f"unreadable PLY: header line {number} ({raw.decode('latin-1').strip()!r})",
                             "unreadable") from None
    if order is None:
        raise InputError(source, "unreadable PLY: no 'format' line", "unreadable")
    if len({e.name for e in elements}) != len(elements):
        raise InputError(source, "unreadable PLY: its header names an element twice", "unreadable")
    for e in elements:
        if len({p.name for p in e.properties}) != len(e.properties):
            raise InputError(source, f"unreadable PLY: element '{e.name}' names a property twice", "unreadable")
    rows = sum(e.count for e in elements)
    if rows > len(data) - newline:
        raise InputError(source, f"PLY header declares {rows} rows, more than its {len(data)} bytes can hold",
                         "unreadable")
    return order, [_PlyElement(e.name, e.count, tuple(e.properties)) for e in elements], newline + 1


def _ply_binary(data: bytes, pos: int, element: _PlyElement, order: str, source: str) -> tuple[dict, int]:
    """One binary element from ``pos``: {property: (count,) array, or for a list a (count, k)
    array when every row's list has k items, else a list of arrays}, and the position after it."""
    def truncated() -> InputError:
        return InputError(source, f"PLY body ends inside its {element.count} '{element.name}' rows", "unreadable")

    fields, pos0 = [], pos
    for p in element.properties:  # a fixed layout: each list as long as in the first row
        if p.count_type is None:
            fields.append((p.name, order + p.type))
            continue
        count_dt = np.dtype(order + p.count_type)
        offset = pos + (np.dtype(fields).itemsize if fields else 0)
        if element.count == 0:
            k = 0
        elif offset + count_dt.itemsize > len(data):
            raise truncated()
        else:
            k = int(np.frombuffer(data, count_dt, 1, offset)[0])
        fields += [(p.name + "\0count", count_dt.str), (p.name, order + p.type, (k,))]
    try:
        row = np.dtype(fields)
    except (ValueError, TypeError):  # e.g. a property named twice
        raise InputError(source, f"unreadable PLY: element '{element.name}' has unusable properties",
                         "unreadable") from None
    if pos + element.count * row.itemsize <= len(data):
        rows = np.frombuffer(data, row, element.count, pos)
        lists = [p for p in element.properties if p.count_type is not None]
        if all((rows[p.name + "\0count"] == rows.dtype[p.name].shape[0]).all() for p in lists):
            return {p.name: rows[p.name] for p in element.properties}, pos + element.count * row.itemsize
    # Lists of varying length: row by row, each bounded by the bytes left.
    pos, out = pos0, {p.name: [] for p in element.properties}
    for _ in range(element.count):
        for p in element.properties:
            dt = np.dtype(order + (p.count_type or p.type))
            if pos + dt.itemsize > len(data):
                raise truncated()
            value = np.frombuffer(data, dt, 1, pos)
            pos += dt.itemsize
            if p.count_type is not None:
                item = np.dtype(order + p.type)
                k = int(value[0])
                if k < 0 or pos + k * item.itemsize > len(data):
                    raise truncated()
                value, pos = np.frombuffer(data, item, k, pos), pos + k * item.itemsize
            out[p.name].append(value if p.count_type is not None else value[0])
    return {p.name: (np.array(out[p.name]) if p.count_type is None else out[p.name]) for p in element.properties}, pos


def _ply_ascii_line(body: bytes, token: int) -> int:
    """The line (1-based, within ``body``) that holds the ``token``-th whitespace-separated token."""
    seen = 0
    for number, line in enumerate(body.split(b"\n"), start=1):
        seen += len(line.split())
        if seen > token:
            return number
    return number


def _ply_ascii(body: bytes, tokens: list[bytes], pos: int, element: _PlyElement, want: set[str],
               error: Callable[[int, str], InputError]) -> tuple[dict, int]:
    """One ASCII element from token ``pos`` of ``tokens`` (``body.split()``): the ``want``ed
    properties as for ``_ply_binary``, and the token after it. ``error(token, message)`` makes
    the InputError naming the line."""
    def token(index: int) -> bytes:
        if index >= len(tokens):
            raise error(len(tokens), f"PLY body ends inside its {element.count} '{element.name}' rows")
        return tokens[index]

    props = element.properties
    if all(p.count_type is None for p in props):  # one row: len(props) numbers
        width = len(props)
        if pos + element.count * width > len(tokens):
            held = (len(tokens) - pos) // width
            what = "vertices" if element.name == "vertex" else f"'{element.name}' rows"
            raise error(len(tokens), f"PLY header declares {element.count} {what}, the file holds {held}")
        out = {}
        for i, p in enumerate(props):
            if p.name in want:
                column = tokens[pos + i:pos + element.count * width:width]
                try:  # a 'float' property holds what its binary twin would: the float32 nearest the text
                    with np.errstate(over="ignore"):  # past float32: inf, refused as non-finite
                        out[p.name] = np.array(column, np.float64).astype(np.float32 if p.type == "f4" else np.float64)
                except ValueError:
                    bad = next(j for j, t in enumerate(column) if not _is_float(t))
                    raise error(pos + i + bad * width, f"malformed number in '{element.name}' row {bad}") from None
        return out, pos + element.count * width
    if len(props) == 1 and element.count and pos < len(tokens):  # a face element: 'k i1 .. ik' rows
        k = tokens[pos]
        stop = pos + element.count * (int(k) + 1 if k.isdigit() else 0)
        if k.isdigit() and stop <= len(tokens) and tokens[pos:stop:int(k) + 1].count(k) == element.count:
            buf = np.frombuffer(body, np.uint8)
            starts, ends = _tokens(buf)  # the same tokens, as byte offsets
            at = (pos + 1 + np.arange(element.count)[:, None] * (int(k) + 1) + np.arange(int(k))).ravel()
            try:
                return {props[0].name: _ints(buf, starts[at], ends[at]).reshape(element.count, int(k))}, stop
            except (ValueError, OverflowError):
                pass  # the row at fault is named below
    out = {p.name: [] for p in props}
    for row in range(element.count):
        for p in props:
            try:
                if p.count_type is None:
                    out[p.name].append(float(token(pos)))
                    pos += 1
                    continue
                k = int(token(pos))
                if k < 0 or pos + 1 + k > len(tokens):
                    raise error(len(tokens), f"PLY body ends inside its {element.count} '{element.name}' rows")
                out[p.name].append(np.array(tokens[pos + 1:pos + 1 + k], np.int64))
                pos += 1 + k
            except (ValueError, OverflowError):
                raise error(pos, f"malformed number in '{element.name}' row {row}") from None
    with np.errstate(over="ignore"):
        return {p.name: (np.array(out[p.name], np.float32 if p.type == "f4" else np.float64) if p.count_type is None
                         else out[p.name]) for p in props}, pos


def _is_float(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def read_ply(data: bytes, source: str, faces: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """ASCII or binary (either byte order) PLY: the ``vertex`` element's x, y, z (any types,
    among any other properties) in file order, and the ``face`` element's vertex lists
    fan-triangulated. Without ``faces`` (a frame of a known topology) no element after the
    vertices is read: (V, 3), None."""
    data = bytes(data)
    order, elements, pos = _ply_header(data, source)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise InputError(source, "unreadable PLY: no 'vertex' element", "unreadable")
    vertex = elements[names.index("vertex")]
    if not {"x", "y", "z"} <= {p.name for p in vertex.properties if p.count_type is None}:
        raise InputError(source, "unreadable PLY: its vertices have no x, y, z", "unreadable")
    last = names.index("face") if faces and "face" in names else names.index("vertex")
    got = {}
    if order:
        for element in elements[:last + 1]:
            got[element.name], pos = _ply_binary(data, pos, element, order, source)
    else:
        body = data[pos:]
        scalars = all(p.count_type is None for p in vertex.properties)
        if elements[0] is vertex and last == 0 and scalars:  # a frame: the tokens of its vertex rows will do
            tokens = body.split(None, vertex.count * len(vertex.properties))
            del tokens[vertex.count * len(vertex.properties):]  # the rest of the body, in one piece
        else:
            tokens = body.split()
        offset = data[:pos].count(b"\n")

        def error(token: int, message: str) -> InputError:
            return InputError(source, f"line {offset + _ply_ascii_line(body, token)}: {message}", "unreadable")

        at = 0
        for element in elements[:last + 1]:
            want = {"x", "y", "z"} if element is vertex else {p.name for p in element.properties}
            got[element.name], at = _ply_ascii(body, tokens, at, element, want, error)
    verts = np.empty((vertex.count, 3))
    for i, c in enumerate("xyz"):
        verts[:, i] = got["vertex"][c]  # a cast into place: several times faster than astype, then stack
    face = got.get("face", {})
    face_lists = [p for p in elements[names.index("face")].properties if p.count_type] if "face" in got else []
    face_lists.sort(key=lambda p: p.name not in _PLY_FACE_LISTS)  # by name, else the first list (as trimesh)
    if not face_lists or not len(face[face_lists[0].name]):
        return verts, None
    if np.dtype(face_lists[0].type).kind == "f":
        raise InputError(source, "unreadable PLY: its face lists hold floats, not vertex indices", "unreadable")
    polys = face[face_lists[0].name]
    if isinstance(polys, np.ndarray):  # every face k vertices
        index, counts = polys.astype(np.int64).ravel(), np.full(len(polys), polys.shape[1])
    else:
        index = np.concatenate(polys).astype(np.int64)
        counts = np.array([len(p) for p in polys])
    if index.size and (index.min() < 0 or index.max() >= len(verts)):
        raise InputError(source, "a face refers to a vertex that does not exist", "unreadable")
    tris = _fan(index, counts)
    return verts, tris if len(tris) else None


_VTK_TYPES = {"float": ">f4", "double": ">f8", "int": ">i4", "unsigned_int": ">u4", "short": ">i2",
              "unsigned_short": ">u2", "long": ">i8", "unsigned_long": ">u8", "vtktypeint64": ">i8",
              "vtktypeint32": ">i4", "char": ">i1", "unsigned_char": ">u1"}


class _VTKCursor:
    """Walks a legacy VTK file: text lines, then ASCII or big-endian binary blocks."""

    def __init__(self, data: bytes, binary: bool, pos: int, source: str) -> None:
        self.data, self.binary, self.pos, self.source = data, binary, pos, source

    def line(self) -> str | None:
        while self.pos < len(self.data):
            end = self.data.find(b"\n", self.pos)
            end = len(self.data) if end < 0 else end
            text = self.data[self.pos:end].decode("latin-1").strip()
            self.pos = end + 1
            if text:
                return text
        return None

    def values(self, count: int, type_name: str) -> np.ndarray:
        """The next ``count`` values: a binary block checked against the bytes left, or ASCII
        tokens read line by line as they come (never allocated from ``count``)."""
        if count < 0:
            raise InputError(self.source, f"VTK count {count} is negative", "unreadable")
        dtype = np.dtype(_VTK_TYPES.get(type_name.lower(), ">f4"))
        if self.binary:
            nbytes = count * dtype.itemsize
            if self.pos + nbytes > len(self.data):
                raise InputError(self.source, "VTK binary block is truncated", "unreadable")
            out = np.frombuffer(self.data, dtype, count, self.pos)
            self.pos += nbytes
            return out
        tokens: list[bytes] = []
        while len(tokens) < count:
            end = self.data.find(b"\n", self.pos)
            end = len(self.data) if end < 0 else end
            if self.pos >= len(self.data):
                raise InputError(self.source, f"VTK data ends after {len(tokens)} of {count} values", "unreadable")
            tokens.extend(self.data[self.pos:end].split())
            self.pos = end + 1
        return np.array(tokens[:count], dtype=np.float64 if dtype.kind == "f" else np.int64)


def _legacy_cells(flat: np.ndarray, source: str) -> list[np.ndarray]:
    """Cells of a legacy (before 5.0) cell list: each its point count n, then n point ids."""
    cells, i = [], 0
    while i < len(flat):
        n = int(flat[i])
        cell = flat[i + 1:i + 1 + n]
        if n < 0 or len(cell) != n:  # a negative count would never advance
            raise InputError(source, f"VTK cell of {n} points does not fit its cell list", "unreadable")
        cells.append(cell)
        i += 1 + n
    return cells


def read_vtk(data: bytes, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Legacy VTK POLYDATA, ASCII or BINARY, versions 2.0–5.1.

    Parsed here: meshio (maintained) reads legacy VTK but not its POLYDATA datasets, and the
    ``vtk`` wheel is a ~100 MB dependency for this one reader.
    """
    data = bytes(data)  # bytes methods for the text; a mesh is small
    head = data[:256].split(b"\n", 3)
    if len(head) < 4 or not head[0].startswith(b"# vtk DataFile Version"):
        raise InputError(source, "not a legacy VTK file (no '# vtk DataFile Version' header)", "unreadable")
    version = head[0].decode("latin-1").split("Version")[-1].strip()
    mode = head[2].strip().upper()
    if mode not in (b"ASCII", b"BINARY"):
        raise InputError(source, f"VTK storage {mode.decode('latin-1')!r}, expected ASCII or BINARY", "unreadable")
    cur = _VTKCursor(data, mode == b"BINARY", len(head[0]) + len(head[1]) + len(head[2]) + 3, source)
    dataset = (cur.line() or "").split()
    if dataset[:2] != ["DATASET", "POLYDATA"]:
        raise InputError(source, f"VTK {' '.join(dataset[1:2]) or 'dataset'} is not POLYDATA", "unreadable")
    points, faces = None, []
    try:
        while (line := cur.line()) is not None:
            words = line.split()
            key = words[0].upper()
            if key == "POINTS":
                n = int(words[1])
                points = cur.values(3 * n, words[2]).astype(np.float64).reshape(n, 3)
            elif key in ("POLYGONS", "VERTICES", "LINES", "TRIANGLE_STRIPS"):
                if version.startswith("5"):
                    n_off, n_conn = int(words[1]), int(words[2])
                    offsets = cur.values(n_off, cur.line().split()[1]).astype(np.int64)
                    conn = cur.values(n_conn, cur.line().split()[1]).astype(np.int64)
                    if len(offsets) and (offsets[0] != 0 or offsets[-1] != len(conn) or np.any(np.diff(offsets) < 0)):
                        raise InputError(source, "VTK cell offsets do not run from 0 up to the connectivity's end",
                                         "unreadable")
                    cells = [conn[a:b] for a, b in itertools.pairwise(offsets)]
                else:
                    cells = _legacy_cells(cur.values(int(words[2]), "int").astype(np.int64), source)
                if key == "POLYGONS":
                    faces.extend((c[0], c[k], c[k + 1]) for c in cells for k in range(1, len(c) - 1))
            elif key in ("POINT_DATA", "CELL_DATA", "FIELD"):
                break  # attributes follow; the geometry is complete
    except (ValueError, IndexError, AttributeError, OverflowError) as exc:
        raise InputError(source, f"malformed VTK ({exc})", "unreadable") from None
    if points is None:
        raise InputError(source, "VTK file has no POINTS", "unreadable")
    return points, _in_range(np.array(faces, dtype=np.int64).reshape(-1, 3), len(points), source) if faces else None


def read_mesh(data: bytes, source: str, faces: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices (V, 3) float64 in file order and triangles (F, 3) int64 or None, by file suffix.
    Without ``faces`` (a frame, whose topology is its template's) OBJ and PLY faces are not read."""
    name = source.lower()
    if name.endswith(".obj"):
        verts, faces = read_obj(data, source, faces)
    elif name.endswith(".ply"):
        verts, faces = read_ply(data, source, faces)
    elif name.endswith(".vtk"):
        verts, faces = read_vtk(data, source)
    else:
        raise InputError(source, "not a mesh file (.obj, .ply or .vtk expected)", "unreadable")
    if not np.isfinite(verts).all():
        raise InputError(source, "non-finite vertex coordinates (NaN or Inf)", "non_finite")
    return verts, faces


def write_obj(path_or_file, vertices: np.ndarray, faces: np.ndarray, with_uv_normals: bool = False) -> None:
    """Write an OBJ (a path: atomically). With ``with_uv_normals`` it carries ``vt``/``vn`` lines and ``f v/vt/vn``
    faces, as BIWI's original templates likely do."""
    out = io.StringIO()
    out.write("# written by fxh\n")
    np.savetxt(out, vertices, fmt="v %.6f %.6f %.6f")
    f1 = np.asarray(faces, dtype=np.int64) + 1
    if with_uv_normals:
        uv = (vertices[:, :2] - vertices[:, :2].min(0)) / np.ptp(vertices[:, :2], 0).clip(1e-12)
        np.savetxt(out, uv, fmt="vt %.6f %.6f")
        np.savetxt(out, np.tile([0.0, 0.0, 1.0], (len(vertices), 1)), fmt="vn %.1f %.1f %.1f")
        np.savetxt(out, np.repeat(f1, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")
    else:
        np.savetxt(out, f1, fmt="f %d %d %d")
    text = out.getvalue().encode()
    if hasattr(path_or_file, "write"):
        path_or_file.write(text)
    else:
        write_bytes(path_or_file, text)
