"""The shard format: the only code that knows the tar layout (``ShardWriter`` writes it,
``read_tar_index`` and ``TarCheck`` read it back).

A shard is an uncompressed POSIX ustar archive (readable by ``tar``, ``webdataset`` and any
tar library). A sample's members are adjacent and share the key (no dots), e.g.::

    F1_41.vertices.npy   (T, V, 3) float32, normalised units        (or F1_41.offsets.npy,
    F1_41.audio.npy      (N,) float32, 16 kHz mono, raw scale          float16, from the template)
    F1_41.framestats.npy (T, 4) float64  (codetalker recipe only: per-frame mean xyz, sqrt area)
    F1_41.json           sample metadata

The audio member holds the whole recording (N samples); its first ⌊T·16000/fps⌋ samples are the
span aligned with the T frames (the sample's ``audio_aligned``, since schema 2).

Headers carry fixed metadata (mtime 0, uid/gid 0, mode 0644) so the same content gives the same
bytes. Member data starts on a 512-byte tar block and a ``.npy`` header is a multiple of 64
bytes long, so every array starts 64-byte aligned and the manifest's ``data_offset`` lets a
reader memory-map it in place.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import tarfile
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from fxh_data.dataset.records import Member
from fxh_data.errors import DatasetError
from fxh_data.io.atomic import temporary_name

BLOCK = tarfile.BLOCKSIZE  # 512 bytes, the tar record unit (as io.archive's)
SHARD_PATTERN = "shard-{:06d}.tar"
SHARD_NAME = re.compile(r"^shard-\d{6}\.tar$")  # the names SHARD_PATTERN makes

# A sample's members, named ``<key>.<member>``.
VERTICES = "vertices.npy"  # (T, V, 3) float32, normalised units
OFFSETS = "offsets.npy"  # (T, V, 3) float16 offsets from the normalised template (--float16)
AUDIO = "audio.npy"  # (N,) float32, 16 kHz mono: the whole recording
FRAMESTATS = "framestats.npy"  # (T, 4) float64: per-frame mean xyz, sqrt area (codetalker recipe)
META = "json"  # the sample's metadata
_VERTEX_MEMBERS = {"float32": (VERTICES, np.dtype("<f4")), "float16": (OFFSETS, np.dtype("<f2"))}
VERTEX_ENCODINGS = tuple(_VERTEX_MEMBERS)  # a dataset's ``vertex_encoding``s


def vertex_member(encoding: str) -> tuple[str, np.dtype]:
    """The member holding a sample's vertices in a dataset of this ``vertex_encoding``, and its dtype."""
    return _VERTEX_MEMBERS[encoding]


def npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    """The exact ``.npy`` (format 1.0) header numpy writes for a C-ordered array."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue()


def read_npy_header(head: bytes) -> tuple[tuple[int, int], np.dtype, tuple[int, ...], bool, int]:
    """Parse the start of a ``.npy``: (version, dtype, shape, fortran order, data offset).
    ValueError for anything that is not a plain-data ``.npy`` header (object arrays included:
    they would need pickle)."""
    buf = io.BytesIO(head)
    version = np.lib.format.read_magic(buf)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(buf)
    elif version in ((2, 0), (3, 0)):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(buf)
    else:
        raise ValueError(f"npy version {version}")
    if dtype.hasobject:
        raise ValueError("an array of Python objects")
    return version, dtype, tuple(shape), fortran, buf.tell()


def member_size(dtype: np.dtype, shape: tuple[int, ...]) -> int:
    return len(npy_header(dtype, shape)) + int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize


def tar_bytes(sizes: Iterable[int]) -> int:
    """Bytes that members of these data sizes take in a tar (header + padded data)."""
    return sum(BLOCK + -(-s // BLOCK) * BLOCK for s in sizes)


def _header(name: str, size: int) -> bytes:
    info = tarfile.TarInfo(name)
    info.size = size
    info.mtime = 0
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    return info.tobuf(format=tarfile.USTAR_FORMAT, encoding="utf-8", errors="strict")


class ShardWriter:
    """Writes one shard under a temporary name; ``close`` fsyncs and renames it into place, so a
    final name never holds a partial file."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.tmp = temporary_name(path)
        self.file = open(self.tmp, "wb")
        self.sha256 = hashlib.sha256()
        self.offset = 0

    def _write(self, data) -> None:
        self.file.write(data)
        self.sha256.update(data)
        self.offset += len(data)

    def add(self, name: str, size: int, chunks: Iterable[bytes]) -> Member:
        """Append a member of ``size`` bytes given as chunks; returns where it lies (``offset`` of
        its data in the shard, ``size``, ``sha256``)."""
        self._write(_header(name, size))
        start = self.offset
        digest = hashlib.sha256()
        for chunk in chunks:
            digest.update(chunk)
            self._write(chunk)
        if self.offset - start != size:
            raise RuntimeError(f"{name}: wrote {self.offset - start} bytes, announced {size}")
        pad = -size % BLOCK
        if pad:
            self._write(b"\0" * pad)
        return Member(start, size, digest.hexdigest())

    def add_array(self, name: str, dtype: np.dtype, shape: tuple[int, ...], chunks: Iterable[np.ndarray]) -> Member:
        """Append a ``.npy`` member whose data arrives as C-ordered chunks of ``dtype``; its
        ``Member`` also gives where the array data starts (``data_offset``), ``dtype`` and ``shape``."""
        header = npy_header(dtype, shape)
        body = (np.ascontiguousarray(c, dtype=dtype).data.cast("B") for c in chunks)
        m = self.add(name, member_size(dtype, shape), _prepend(header, body))
        return Member(m.offset, m.size, m.sha256, m.offset + len(header), np.dtype(dtype).str,
                      tuple(int(n) for n in shape))

    def close(self) -> tuple[str, int]:
        """Finish (two zero blocks end a tar), fsync, rename. Returns (sha256, size)."""
        self._write(b"\0" * (2 * BLOCK))
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()
        os.replace(self.tmp, self.path)
        return self.sha256.hexdigest(), self.offset

    def abort(self) -> None:
        self.file.close()
        if os.path.exists(self.tmp):
            os.remove(self.tmp)


def _prepend(first: bytes, rest: Iterable) -> Iterable:
    yield first
    yield from rest


def read_tar_index(path: str) -> list[tuple[str, int, int]]:
    """(name, data offset, size) of every member, parsed with the standard library's tarfile."""
    with tarfile.open(path, "r:") as tf:
        return [(m.name, m.offset_data, m.size) for m in tf.getmembers()]


@dataclass(frozen=True)
class TarMember:
    """A tar member as the manifest records it: its ``name`` in the shard (``<key>.<member>``),
    ``offset`` of its data in the shard, ``size`` (bytes), ``sha256`` (hex) of the data."""

    name: str
    offset: int
    size: int
    sha256: str


class TarCheck:
    """Follows a shard's tar stream chunk by chunk (``feed`` each chunk as it arrives, ``finish``
    after the last; ``url`` names the stream in messages): parses each header as it passes (the standard
    library's ``tarfile.TarInfo.frombuf``, which checks the header's checksum), requires the member
    the manifest records at that data offset with that size, and hashes its data; raises
    DatasetError naming the URL and the member at the first fault. Nothing is allocated from a
    header's size field: data is hashed as it arrives, the manifest's size says when it ends."""

    def __init__(self, url: str, members: dict[str, TarMember]) -> None:
        self.url = url
        self.members = members
        self.pos = 0  # bytes of the stream consumed
        self.header = bytearray()  # the header block arriving
        self.current: TarMember | None = None  # the member whose data is arriving
        self.remaining = 0  # its data bytes still to come
        self.digest = hashlib.sha256()
        self.padding = 0  # zero bytes up to the next 512-byte block
        self.ended = False  # past the first all-zero block, the end of the archive
        self.seen: set[str] = set()

    def feed(self, chunk: bytes) -> None:
        view = memoryview(chunk)
        i = 0
        while i < len(view):
            if self.remaining:
                take = min(self.remaining, len(view) - i)
                self.digest.update(view[i:i + take])
                self.remaining -= take
                if not self.remaining:
                    self._member_done()
            elif self.padding:
                take = min(self.padding, len(view) - i)
                self.padding -= take
            elif self.ended:  # the closing zero blocks: the shard's sha256 covers them
                take = len(view) - i
            else:
                take = min(BLOCK - len(self.header), len(view) - i)
                self.header += view[i:i + take]
            i += take
            self.pos += take
            if len(self.header) == BLOCK:
                self._start_member()

    def where(self) -> str:
        """Where the stream stopped, for a truncation message."""
        return f", inside member {self.current.name}" if self.current is not None else ""

    def finish(self) -> None:
        """After the last byte: every member the manifest lists must have passed."""
        missing = sorted(set(self.members) - self.seen)
        if self.current is not None or self.header or not self.ended:
            raise DatasetError(f"{self.url}: the tar stream ends before its end-of-archive blocks{self.where()}")
        if missing:
            raise DatasetError(f"{self.url}: member {missing[0]} is not in the shard ({len(missing)} missing)")

    def _start_member(self) -> None:
        block = bytes(self.header)
        self.header.clear()
        if block == bytes(BLOCK):
            self.ended = True
            return
        try:
            info = tarfile.TarInfo.frombuf(block, "utf-8", "strict")
        except (tarfile.HeaderError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{self.url}: bad tar header at byte {self.pos - BLOCK} ({exc})") from None
        member = self.members.get(info.name)
        if member is None or info.name in self.seen or not info.isreg():
            raise DatasetError(f"{self.url}: member {info.name} at byte {self.pos - BLOCK} is not one the manifest "
                               "lists (or comes twice)")
        if (self.pos, info.size) != (member.offset, member.size):
            raise DatasetError(f"{self.url}: member {info.name}: {info.size} bytes at byte {self.pos}, the manifest "
                               f"says {member.size} at {member.offset}")
        self.current, self.remaining, self.padding = member, member.size, -member.size % BLOCK
        self.digest = hashlib.sha256()
        if not self.remaining:
            self._member_done()

    def _member_done(self) -> None:
        member = self.current
        if self.digest.hexdigest() != member.sha256:
            raise DatasetError(f"{self.url}: member {member.name}: sha256 differs from the manifest "
                               "(corrupted in storage or on the way)")
        self.seen.add(member.name)
        self.current = None
