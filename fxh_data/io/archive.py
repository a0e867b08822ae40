"""Safe, streaming access to tar / tar.gz archives and folders.

Nothing is ever extracted to disk: members are read into memory one at a time. Members with
absolute paths, ``..`` components, links or device nodes are never followed; they are reported
through ``problems`` and skipped. Every byte of the archive passes through a sha256 so the
manifest's provenance costs no second read.
"""

from __future__ import annotations

import hashlib
import io
import os
import tarfile
import zlib
from dataclasses import dataclass
from typing import BinaryIO, Callable, Iterator

from isal import igzip
from isal.isal_zlib import error as IsalError

from ..errors import InputError

_CHUNK = 1 << 20
BLOCK = 512
_ZERO_BLOCK = bytes(BLOCK)
_PROGRESS_STEP = 16 << 20
_GZIP_MAGIC = b"\x1f\x8b"
ARCHIVE_SUFFIXES = (".tgz", ".tar.gz", ".tar")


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
_STREAM_ERRORS = (tarfile.TarError, EOFError, zlib.error, IsalError, OSError, ValueError, UnicodeDecodeError)


def _pax_records(data: bytes) -> dict[str, str]:
    """Parse a PAX extended header: records 'LEN key=value\\n'."""
    out, pos = {}, 0
    while pos < len(data):
        space = data.index(b" ", pos)
        length = int(data[pos:space])
        key, _, value = data[space + 1:pos + length - 1].partition(b"=")
        out[key.decode("utf-8")] = value.decode("utf-8", "surrogateescape")
        pos += length
    return out


def _read_exact(f: BinaryIO, n: int) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise EOFError(f"archive ends {n - len(data)} bytes early")
    return data


def _skip(f: BinaryIO, n: int) -> None:
    while n > 0:
        n -= len(_read_exact(f, min(n, _CHUNK)))


def iter_tar_stream(fileobj: BinaryIO, label: str, problems: list[Problem]) -> Iterator[Member]:
    """Yield the regular files of an (uncompressed) tar stream read sequentially from ``fileobj``.

    Headers are decoded and checksum-verified by the standard library (``TarInfo.frombuf``);
    this function only frames the stream (GNU long names, PAX headers), reading each member's
    data with one exact read instead of tarfile's chunked stream buffer, which copies every
    large member several times. ``label`` names the archive in messages (``faces01.tgz`` or
    ``faces01.tgz:faces/F1/01.tar``). A damaged archive raises ``InputError`` naming the last good
    member; members already yielded stay valid for the caller.
    """
    last = "(start)"
    buffer = [bytearray()]
    long_name: str | None = None
    pax: dict[str, str] = {}
    try:
        while True:
            header = bytes(fileobj.read(BLOCK))
            if not header or header == _ZERO_BLOCK:
                break  # end of archive (or a stream without end blocks)
            if len(header) < BLOCK:
                raise EOFError("archive ends inside a header")
            info = tarfile.TarInfo.frombuf(header, "utf-8", "surrogateescape")
            size = int(pax.get("size", info.size))
            padded = -(-size // BLOCK) * BLOCK
            if info.type in (tarfile.GNUTYPE_LONGNAME, tarfile.GNUTYPE_LONGLINK, tarfile.XHDTYPE, tarfile.XGLTYPE):
                data = _read_exact(fileobj, padded)[:size]
                if info.type == tarfile.GNUTYPE_LONGNAME:
                    long_name = data.rstrip(b"\0").decode("utf-8", "surrogateescape")
                elif info.type == tarfile.XHDTYPE:
                    pax = _pax_records(data)
                continue
            raw_name = pax.get("path") or long_name or info.name
            long_name, pax = None, {}
            if info.type not in _REGULAR:
                if not info.isdir():
                    problems.append(Problem(f"{label}:{raw_name}", f"{_member_kind(info)}, ignored", "unsafe_member"))
                _skip(fileobj, padded)
                continue
            name = safe_member_name(raw_name)
            if name is None:
                problems.append(Problem(f"{label}:{raw_name}", "unsafe path (absolute or '..'), ignored", "unsafe_member"))
                _skip(fileobj, padded)
                continue
            last = name
            state = {"read": False}

            def read(size: int = size, source: str = f"{label}:{name}", state: dict = state) -> bytes:
                if state["read"]:
                    raise RuntimeError(f"{source}: member data already consumed")
                state["read"] = True
                try:
                    if size < _CHUNK or not hasattr(fileobj, "readinto"):
                        return _read_exact(fileobj, size)
                    # Large members land in one reused buffer: no fresh allocation (and page
                    # faults) per sequence. The view is valid until the next member.
                    if len(buffer[0]) < size:
                        buffer[0] = bytearray(size)  # a new one: views of the old stay intact
                    view = memoryview(buffer[0])[:size]
                    filled = 0
                    while filled < size:
                        n = fileobj.readinto(view[filled:])
                        if not n:
                            raise EOFError(f"archive ends {size - filled} bytes early")
                        filled += n
                    return view
                except _STREAM_ERRORS as exc:
                    raise InputError(source, f"damaged member: {exc}", "unreadable") from None

            yield Member(name, size, read)
            _skip(fileobj, padded - size if state["read"] else padded)
    except _STREAM_ERRORS as exc:
        raise InputError(label, f"damaged archive after member {last}: {exc}", "unreadable") from None


class _MemoryReader:
    """Reads a bytes object as a stream of zero-copy memoryview slices."""

    def __init__(self, data: bytes) -> None:
        self.view = memoryview(data)
        self.pos = 0

    def read(self, n: int) -> memoryview:
        out = self.view[self.pos:self.pos + n]
        self.pos += len(out)
        return out


def iter_tar_bytes(data: bytes, label: str, problems: list[Problem]) -> Iterator[Member]:
    """Members of a tar (or tar.gz) held in memory, e.g. one BIWI sequence tar. For an
    uncompressed tar, ``read()`` returns zero-copy memoryviews into ``data``."""
    if data[:2] == _GZIP_MAGIC:
        yield from iter_tar_stream(igzip.IGzipFile(fileobj=io.BytesIO(data), mode="rb"), label, problems)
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


def walk_folder(root: str) -> Iterator[tuple[str, str]]:
    """(relative path with '/', absolute path) of every file below ``root``, in sorted order."""
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for fn in sorted(filenames):
            full = os.path.join(dirpath, fn)
            yield os.path.relpath(full, root).replace(os.sep, "/"), full


def digest_file(path: str, progress: Callable[[int], None] | None = None) -> tuple[int, str]:
    """(size, sha256) of a file streamed in 8 MiB blocks: for inputs too large to hold whole."""
    h, size = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while block := f.read(8 << 20):
            h.update(block)
            size += len(block)
            if progress:
                progress(len(block))
    return size, h.hexdigest()


def read_file_hashed(path: str) -> tuple[bytes, str]:
    """Whole file and its sha256 (inputs are opened read-only)."""
    with open(path, "rb") as f:
        data = f.read()
    return data, hashlib.sha256(data).hexdigest()
