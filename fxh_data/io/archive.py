"""Safe, streaming access to tar / tar.gz archives and folders.

Nothing is ever extracted to disk: members are read into memory one at a time, each at most
MAX_MEMBER_BYTES, and nothing is allocated from a size a header claims. Members with
absolute paths, ``..`` components, links or device nodes are never followed; they are reported
through ``problems`` and skipped. Every byte of the archive passes through a sha256 so the
manifest's provenance costs no second read.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import stat
import tarfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import BinaryIO

from isal import igzip
from isal.isal_zlib import error as IsalError

from fxh_data.errors import InputError
from fxh_data.io.names import safe_text

_CHUNK = 1 << 20
BLOCK = tarfile.BLOCKSIZE  # 512 bytes, the tar record unit
_ZERO_BLOCK = bytes(BLOCK)
_PROGRESS_STEP = 16 << 20
_GZIP_MAGIC = b"\x1f\x8b"
ARCHIVE_SUFFIXES = (".tgz", ".tar.gz", ".tar")
# A member is held in memory whole while it is decoded, so it may have at most this many bytes,
# whatever its header claims: BIWI's largest members (sequence tars) are ~100 MB; ten times that
# still fits a laptop. A member claiming more is reported and streamed past, nothing allocated.
MAX_MEMBER_BYTES = 1 << 30
# Folders below a given source that are walked: the corpora's layouts are a few levels deep
# (faces0N/faces/<S>/<seq>/frame_NNN.vl); far deeper is no corpus (a loop of bind mounts, a
# hostile tree) and each message names its path, which this keeps short.
MAX_FOLDER_DEPTH = 64
# A PAX extended header or GNU long name carries a name and a few attributes: GNU tar, bsdtar and
# tarfile write a few hundred bytes. Far more is a damaged or hostile archive, not a longer name.
MAX_EXTENDED_HEADER_BYTES = 1 << 20


@dataclass
class Problem:
    """An input entry that was not used, with the reason (becomes a manifest ``skipped`` record)."""

    source: str
    message: str
    reason: str


@dataclass
class Member:
    """One regular file inside an archive or folder. ``read`` is valid only while iterating."""

    name: str  # normalised relative path ('faces/F1/01.tar')
    size: int
    read: Callable[[], bytes]  # bytes-like: bytes, or a memoryview valid until the next member


class HashingReader(io.RawIOBase):
    """Raw file wrapper that hashes (sha256) and counts every byte read through it."""

    def __init__(self, raw: BinaryIO, progress: Callable[[int], None] | None = None) -> None:
        super().__init__()
        self.raw = raw
        self.sha256 = hashlib.sha256()
        self.nbytes = 0
        self.progress = progress
        self._unreported = 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = self.raw.readinto(buffer)
        view = memoryview(buffer)[:n]
        self.sha256.update(view)
        self.nbytes += n
        if self.progress:
            self._unreported += n
            if self._unreported >= _PROGRESS_STEP or n == 0:
                self.progress(self._unreported)
                self._unreported = 0
        return n

    def drain(self) -> None:
        while self.read(_CHUNK):
            pass


def safe_member_name(name: str) -> str | None:
    """Normalised relative name, or None when the name is absolute or climbs out with ``..``."""
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return None
    parts = [p for p in name.replace("\\", "/").split("/") if p not in ("", ".")]
    if any(p == ".." for p in parts):
        return None
    return "/".join(parts)


def _member_kind(info: tarfile.TarInfo) -> str:
    if info.issym():
        return "symbolic link"
    if info.islnk():
        return "hard link"
    if info.ischr() or info.isblk():
        return "device file"
    if info.isfifo():
        return "fifo"
    return "special member"


_REGULAR = (tarfile.REGTYPE, tarfile.AREGTYPE, tarfile.CONTTYPE)
_EXTENDED = (tarfile.GNUTYPE_LONGNAME, tarfile.GNUTYPE_LONGLINK, tarfile.XHDTYPE, tarfile.XGLTYPE)
_STREAM_ERRORS = (tarfile.TarError, EOFError, zlib.error, IsalError, OSError, ValueError, UnicodeDecodeError)
_PAX_RECORD = re.compile(rb"([0-9]{1,20}) ([^=\n]+)=")  # 'LEN key=' opening a 'LEN key=value\n' record


def _pax_records(data: bytes) -> dict[str, str]:
    """Parse a PAX extended header: records 'LEN key=value\\n', LEN counting the whole record's
    bytes. A record not of that form, or whose LEN does not end it with its newline inside
    ``data``, raises ValueError: a malformed header ends the archive, it never loops."""
    out, pos = {}, 0
    while pos < len(data) and data[pos]:  # NUL padding after the last record ends them
        match = _PAX_RECORD.match(data, pos)
        end = pos + int(match[1]) if match else -1
        if not match or end > len(data) or end <= match.end() or data[end - 1] != 0x0A:
            raise ValueError(f"malformed PAX record at byte {pos} of its header")
        out[match[2].decode("utf-8", "surrogateescape")] = data[match.end():end - 1].decode("utf-8", "surrogateescape")
        pos = end
    return out


def _padded(size: int) -> int:
    """Bytes that ``size`` bytes of member data take in the stream, up to the next header."""
    return -(-size // BLOCK) * BLOCK


def _parse_header(block: bytes) -> tarfile.TarInfo:
    """One 512-byte header, decoded and checksum-verified by the standard library."""
    info = tarfile.TarInfo.frombuf(block, "utf-8", "surrogateescape")
    if info.size < 0:  # base-256 sizes can be negative
        raise ValueError(f"negative member size {info.size}")
    return info


def _data_size(info: tarfile.TarInfo, pax: dict[str, str]) -> int:
    """Bytes of a member's data: its PAX 'size' record if it has one (members over 8 GiB), else its header's."""
    if "size" not in pax:
        return info.size
    if not (pax["size"].isascii() and pax["size"].isdigit()):
        raise ValueError("PAX size record is not a number")
    return int(pax["size"])


def _read_exact(f: BinaryIO, n: int) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise EOFError(f"archive ends {n - len(data)} bytes early")
    return data


def _read_extended(f: BinaryIO, size: int) -> bytes:
    """The ``size`` bytes of a PAX header's records or a GNU long name (and their padding)."""
    if size > MAX_EXTENDED_HEADER_BYTES:
        raise ValueError(f"extended header of {size} bytes, more than the {MAX_EXTENDED_HEADER_BYTES} a name and "
                         "its attributes take")
    return bytes(_read_exact(f, _padded(size))[:size])


def _skip(f: BinaryIO, n: int) -> None:
    """Stream past ``n`` bytes a chunk at a time: memory stays one chunk, whatever ``n`` is."""
    while n > 0:
        got = len(f.read(min(n, _CHUNK)))
        if not got:
            raise EOFError(f"archive ends {n} bytes early")
        n -= got


class _ReusedBuffer:
    """One buffer for the large members of a stream, reused from member to member: no fresh
    allocation (and page faults) per sequence. It grows with the bytes that actually arrive,
    never to the size a header claims, so a lying header costs nothing."""

    def __init__(self) -> None:
        self.data = bytearray()

    def fill(self, stream: BinaryIO, size: int) -> memoryview:
        """The next ``size`` bytes of ``stream``, as a view valid until the next ``fill``."""
        filled = 0
        while filled < size:
            if filled == len(self.data):
                self._grow(filled, min(size, max(2 * filled, _CHUNK)))
            n = stream.readinto(memoryview(self.data)[filled:size])
            if not n:
                raise EOFError(f"archive ends {size - filled} bytes early")
            filled += n
        return memoryview(self.data)[:size]

    def _grow(self, keep: int, capacity: int) -> None:
        grown = bytearray(capacity)
        grown[:keep] = memoryview(self.data)[:keep]
        self.data = grown  # a new buffer, not a resize: views handed out earlier stay intact


class _MemberData:
    """The data of one member of a tar stream: ``read`` once (or never), then ``unread`` bytes
    remain before the next header."""

    def __init__(self, stream: BinaryIO, size: int, source: str, buffer: _ReusedBuffer) -> None:
        self.stream, self.size, self.source, self.buffer = stream, size, source, buffer
        self.started = False

    def read(self) -> bytes:
        """bytes, or a memoryview valid until the next member (of the reused buffer, or of a tar in memory)."""
        if self.started:
            raise RuntimeError(f"{self.source}: member data already consumed")
        if self.size > MAX_MEMBER_BYTES:
            raise InputError(self.source, f"its header claims {self.size} bytes, more than the {MAX_MEMBER_BYTES} "
                             "bytes a member may have", "too_large")
        self.started = True
        try:
            if self.size < _CHUNK or not hasattr(self.stream, "readinto"):
                return _read_exact(self.stream, self.size)  # small, or a zero-copy view of a tar in memory
            return self.buffer.fill(self.stream, self.size)
        except _STREAM_ERRORS as exc:
            raise InputError(self.source, f"damaged member: {exc}", "unreadable") from None
        except MemoryError:  # within the limit, but not within this process's memory
            raise InputError(self.source, f"{self.size} bytes do not fit in memory", "too_large") from None

    def unread(self) -> int:
        """Bytes of data and padding still ahead of the next header."""
        return _padded(self.size) - (self.size if self.started else 0)


def iter_tar_stream(fileobj: BinaryIO, label: str, problems: list[Problem]) -> Iterator[Member]:
    """Yield the regular files of an (uncompressed) tar stream read sequentially from ``fileobj``.

    Headers are decoded and checksum-verified by the standard library (``TarInfo.frombuf``);
    this function only frames the stream (ustar, GNU long names, PAX headers as ``tar
    --format=posix`` and macOS write them), reading each member's data with exact reads instead
    of tarfile's chunked stream buffer, which copies every large member several times. Nothing
    is allocated from a number a header claims: a member over MAX_MEMBER_BYTES raises
    ``InputError`` 'too_large' when read and is streamed past, the data of a member is read as
    it arrives, and a malformed PAX record or an extended header over MAX_EXTENDED_HEADER_BYTES
    damages the archive. ``label`` names the archive in messages (``faces01.tgz`` or
    ``faces01.tgz:faces/F1/01.tar``). A damaged archive raises ``InputError`` naming the last
    good member; members already yielded stay valid for the caller.
    """
    last = "(start)"
    buffer = _ReusedBuffer()
    long_name: str | None = None
    pax: dict[str, str] = {}
    global_pax: dict[str, str] = {}
    try:
        while True:
            header = bytes(fileobj.read(BLOCK))
            if not header or header == _ZERO_BLOCK:
                break  # end of archive (or a stream without end blocks)
            if len(header) < BLOCK:
                raise EOFError("archive ends inside a header")
            info = _parse_header(header)
            if info.type in _EXTENDED:
                data = _read_extended(fileobj, info.size)
                if info.type == tarfile.GNUTYPE_LONGNAME:
                    long_name = data.split(b"\0", 1)[0].decode("utf-8", "surrogateescape")
                elif info.type == tarfile.XHDTYPE:
                    pax = _pax_records(data)
                elif info.type == tarfile.XGLTYPE:
                    global_pax.update(_pax_records(data))
                continue
            records = {**global_pax, **pax}
            size = _data_size(info, records)
            raw_name = records.get("path") or long_name or info.name
            long_name, pax = None, {}
            if info.type not in _REGULAR:
                if not info.isdir():
                    problems.append(Problem(f"{label}:{safe_text(raw_name)}", f"{_member_kind(info)}, ignored",
                                            "unsafe_member"))
                _skip(fileobj, _padded(size))
                continue
            name = safe_member_name(raw_name)
            if name is None:
                problems.append(Problem(f"{label}:{safe_text(raw_name)}", "unsafe path (absolute or '..'), ignored",
                                        "unsafe_member"))
                _skip(fileobj, _padded(size))
                continue
            last = name
            member = _MemberData(fileobj, size, f"{label}:{safe_text(name)}", buffer)
            yield Member(name, size, member.read)
            _skip(fileobj, member.unread())
    except _STREAM_ERRORS as exc:
        raise InputError(label, f"damaged archive after member {safe_text(last)}: {exc}", "unreadable") from None


class _MemoryReader:
    """Reads a bytes object as a stream of zero-copy memoryview slices."""

    def __init__(self, data: bytes) -> None:
        self.view = memoryview(data)
        self.pos = 0

    def read(self, n: int) -> memoryview:
        out = self.view[self.pos:self.pos + n]
        self.pos += len(out)
        return out


class _InflateLimit:
    """Passes reads through, raising ``InputError`` 'too_large' once more than ``limit`` bytes
    have come out in all: a gzip bomb stops at the limit, not at the end of its zeros."""

    def __init__(self, stream: BinaryIO, limit: int, source: str) -> None:
        self.stream, self.limit, self.source = stream, limit, source
        self.nbytes = 0

    def read(self, n: int) -> bytes:
        data = self.stream.read(n)
        self._count(len(data))
        return data

    def readinto(self, buffer) -> int:
        n = self.stream.readinto(buffer)
        self._count(n)
        return n

    def _count(self, n: int) -> None:
        self.nbytes += n
        if self.nbytes > self.limit:
            raise InputError(self.source, f"inflates to more than {self.limit} bytes, the limit for a member",
                             "too_large")


def iter_tar_bytes(data: bytes, label: str, problems: list[Problem]) -> Iterator[Member]:
    """Members of a tar (or tar.gz) held in memory, e.g. one BIWI sequence tar. For an
    uncompressed tar, ``read()`` returns zero-copy memoryviews into ``data``. A compressed one
    may inflate to MAX_MEMBER_BYTES in all: its caller keeps its members together, so the
    limit that bounds one member bounds them all (``InputError`` 'too_large' past it)."""
    if data[:2] == _GZIP_MAGIC:
        inflated = igzip.IGzipFile(fileobj=io.BytesIO(data), mode="rb")
        yield from iter_tar_stream(_InflateLimit(inflated, MAX_MEMBER_BYTES, label), label, problems)
    else:
        yield from iter_tar_stream(_MemoryReader(data), label, problems)


class ArchiveReader:
    """Stream one archive file from disk: ``members()`` then ``sha256`` / ``size`` of the file."""

    def __init__(self, path: str, label: str, progress: Callable[[int], None] | None = None) -> None:
        self.path = path
        self.label = label
        self.progress = progress
        self.sha256 = ""
        self.size = 0

    def members(self, problems: list[Problem]) -> Iterator[Member]:
        with open(self.path, "rb") as raw:
            hashed = HashingReader(raw, self.progress)
            head = raw.read(2)
            raw.seek(0)
            if head == _GZIP_MAGIC:
                stream: BinaryIO = igzip.IGzipFile(fileobj=hashed, mode="rb")
            elif self.path.endswith((".tgz", ".gz")):
                raise InputError(self.label, "not a gzip file", "unreadable")
            else:
                stream = hashed
            yield from iter_tar_stream(stream, self.label, problems)
            try:
                # Read what tarfile left (end blocks, gzip trailer): checks the CRC and completes the hash.
                while stream.read(_CHUNK):
                    pass
            except _STREAM_ERRORS as exc:
                raise InputError(self.label, f"damaged archive at its end: {exc}", "unreadable") from None
            hashed.drain()
            self.sha256 = hashed.sha256.hexdigest()
            self.size = hashed.nbytes


def is_archive(name: str) -> bool:
    return name.lower().endswith(ARCHIVE_SUFFIXES)


def file_kind(path: str) -> str | None:
    """None for a regular file (or a symbolic link to one); else what it is, in words, found
    without opening it: a fifo, socket or device is never opened for reading (it could block
    forever or never end)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "broken symbolic link" if os.path.islink(path) else "no such file or folder"
    except OSError as exc:
        return f"cannot be examined ({exc.strerror})"
    if stat.S_ISREG(mode):
        return None
    for test, kind in ((stat.S_ISDIR, "folder"), (stat.S_ISFIFO, "fifo"), (stat.S_ISSOCK, "socket"),
                       (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device")):
        if test(mode):
            return kind
    return "special file"


def walk_folder(root: str) -> Iterator[tuple[str, str, str | None]]:
    """(relative path with '/', absolute path, problem) of every entry below ``root``, in sorted
    order (a folder's files, then each of its folders in turn). ``problem`` is None for a regular
    file, else why it is not read (a fifo, socket, device, broken link, a linked folder, which is
    not followed, an unreadable folder, or a folder more than ``MAX_FOLDER_DEPTH`` levels below
    ``root``, named once for all it holds). Iterative: no recursion on the input's depth."""
    pending: list[tuple[str, int]] = [("", 0)]  # (folder relative to root, its depth): a stack, depth first
    while pending:
        rel, depth = pending.pop()
        folder = os.path.join(root, rel) if rel else root
        try:
            with os.scandir(folder) as it:
                entries = list(it)
        except OSError as exc:
            yield rel or ".", folder, f"unreadable folder ({exc.strerror})"
            continue
        folders, files = [], []
        for e in entries:
            try:
                is_dir = e.is_dir()  # (follows a link: a linked folder is named, not followed)
            except OSError:
                is_dir = False
            (folders if is_dir else files).append(e.name)
        linked = {d for d in folders if os.path.islink(os.path.join(folder, d))}
        for name in sorted(files + list(linked)):
            full = os.path.join(folder, name)
            kind = "symbolic link to a folder (not followed)" if name in linked else file_kind(full)
            yield f"{rel}/{name}" if rel else name, full, kind
        below = sorted(d for d in folders if d not in linked)
        if depth == MAX_FOLDER_DEPTH:
            for name in below:
                yield (f"{rel}/{name}", os.path.join(folder, name),
                       f"folder more than {MAX_FOLDER_DEPTH} levels deep (it and all below it)")
            continue
        pending.extend((f"{rel}/{name}" if rel else name, depth + 1) for name in reversed(below))


def open_regular(path: str, label: str | None = None) -> BinaryIO:
    """Open an input read-only, refusing anything but a regular file before a byte is read (the
    non-blocking open cannot hang on a fifo; fstat checks what was actually opened)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise InputError(label or safe_text(path), f"{file_kind(path) or 'special file'}, not read", "unsafe_member")
    if hasattr(os, "set_blocking"):
        os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def digest_file(path: str, progress: Callable[[int], None] | None = None) -> tuple[int, str]:
    """(size, sha256) of a file streamed in 8 MiB blocks: for inputs too large to hold whole."""
    h, size = hashlib.sha256(), 0
    with open_regular(path) as f:
        while block := f.read(8 << 20):
            h.update(block)
            size += len(block)
            if progress:
                progress(len(block))
    return size, h.hexdigest()


def read_file_hashed(path: str, label: str | None = None) -> tuple[bytes, str]:
    """Whole file and its sha256 (inputs are opened read-only); the same limit as an archive
    member's (MAX_MEMBER_BYTES) holds for a file that is read whole."""
    with open_regular(path, label) as f:
        size = os.fstat(f.fileno()).st_size
        if size > MAX_MEMBER_BYTES:
            raise InputError(label or safe_text(path), f"{size} bytes, more than the {MAX_MEMBER_BYTES} a file read "
                             "whole may have", "too_large")
        try:
            data = f.read()
        except MemoryError:  # within the limit, but not within this process's memory
            raise InputError(label or safe_text(path), f"{size} bytes do not fit in memory", "too_large") from None
    return data, hashlib.sha256(data).hexdigest()
