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

from ..errors import InputError

_CHUNK = 1 << 20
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
    read: Callable[[], bytes]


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


def _member_reader(tf: tarfile.TarFile, info: tarfile.TarInfo, label: str) -> Callable[[], bytes]:
    def read() -> bytes:
        try:
            return tf.extractfile(info).read()
        except (tarfile.TarError, EOFError, zlib.error, OSError, ValueError) as exc:
            raise InputError(label, f"damaged member: {exc}", "unreadable") from None
    return read


def iter_tar_stream(fileobj: BinaryIO, label: str, problems: list[Problem]) -> Iterator[Member]:
    """Yield the regular files of an (uncompressed) tar stream read sequentially from ``fileobj``.

    ``label`` names the archive in messages (``faces01.tgz`` or ``faces01.tgz:faces/F1/01.tar``).
    A damaged archive raises ``InputError`` naming the last good member; members already yielded
    stay valid for the caller.
    """
    last = "(start)"
    try:
        with tarfile.open(fileobj=fileobj, mode="r|", bufsize=_CHUNK) as tf:
            for info in tf:
                if info.isdir():
                    continue
                name = safe_member_name(info.name)
                if name is None:
                    problems.append(Problem(f"{label}:{info.name}", "unsafe path (absolute or '..'), ignored", "unsafe_member"))
                    continue
                if not info.isreg():
                    problems.append(Problem(f"{label}:{name}", f"{_member_kind(info)}, ignored", "unsafe_member"))
                    continue
                last = name
                yield Member(name, info.size, _member_reader(tf, info, f"{label}:{name}"))
    except (tarfile.TarError, EOFError, zlib.error, OSError, ValueError) as exc:
        raise InputError(label, f"damaged archive after member {last}: {exc}", "unreadable") from None


def iter_tar_bytes(data: bytes, label: str, problems: list[Problem]) -> Iterator[Member]:
    """Members of a tar (or tar.gz) held in memory, e.g. one BIWI sequence tar."""
    raw = io.BytesIO(data)
    if data[:2] == _GZIP_MAGIC:
        yield from iter_tar_stream(igzip.IGzipFile(fileobj=raw, mode="rb"), label, problems)
    else:
        yield from iter_tar_stream(raw, label, problems)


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
            except (EOFError, zlib.error, OSError) as exc:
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


def read_file_hashed(path: str) -> tuple[bytes, str]:
    """Whole file and its sha256 (inputs are opened read-only)."""
    with open(path, "rb") as f:
        data = f.read()
    return data, hashlib.sha256(data).hexdigest()
