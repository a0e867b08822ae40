"""The arrays of an ``.npz`` (numpy's zip of ``.npy`` members), read with the bounds of an ``.npy``;
an ``.npy`` held in memory, viewed once its header's claim is checked (``npy_view``).

``np.load`` allocates an ``.npz`` member's array from the shape its header claims and inflates
as much as the zip stream gives: a member claiming 10⁹ frames asks for hundreds of GiB, a deflate
bomb inflates to gigabytes. Here the member's ``.npy`` header is checked against the size the zip
declares for it before anything is inflated, that size against MAX_MEMBER_BYTES (the bound of a
file read whole and of an archive member), and the member is inflated in bounded chunks, never past
its declared size: a zip whose header lies about it can cost no more than the bound. The bytes
returned are the member's ``.npy``, for the same reader as a loose ``.npy``.
"""

from __future__ import annotations

import io
import math
import zipfile
import zlib

import numpy as np

from fxh_data.dataset.shards import read_npy_header
from fxh_data.errors import InputError
from fxh_data.io.archive import MAX_MEMBER_BYTES

_CHUNK = 1 << 20  # bytes inflated at a time; the first chunk holds the .npy header of any real array
_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflated"}  # what numpy writes
# What zipfile raises for a damaged or hostile zip (its own checks, and the inflater's).
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError)
MAX_ARRAYS = 4096  # arrays of an .npz of named channels (one per channel): far more than any channel set has
_NPY_HEAD = 1 << 16  # the longest header an .npy of any real array needs, with room to spare


def npz_member(data: bytes, label: str, limit: int = MAX_MEMBER_BYTES) -> bytearray:
    """The ``.npy`` bytes of the one member of the ``.npz`` ``data``; InputError (one line naming
    ``label``) for anything else: not a zip, not exactly one member, an encrypted or unusually
    compressed member, a member over ``limit`` bytes, a header claiming other than the member's
    size, a damaged stream."""
    (only,) = npz_members(data, label, limit, expected=1).values()
    return only


def npz_members(data: bytes, label: str, limit: int = MAX_MEMBER_BYTES, expected: int | None = None
                ) -> dict[str, bytearray]:
    """The ``.npy`` bytes of every member of the ``.npz`` ``data``, by array name (the member's
    name without ``.npy``), in the zip's order: at most ``MAX_ARRAYS`` of them (exactly
    ``expected`` where given), ``limit`` bytes in all; InputError (one line naming ``label``) as
    ``npz_member`` says, or for two members of one name."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            members = z.infolist()
            if expected is not None and len(members) != expected:
                raise InputError(label, f"an .npz of {len(members)} arrays, expected exactly one (T, V, 3)",
                                 "unreadable")
            if len(members) > MAX_ARRAYS:
                raise InputError(label, f"an .npz of {len(members)} arrays, more than the {MAX_ARRAYS} read",
                                 "too_large")
            out: dict[str, bytearray] = {}
            total = 0
            for info in members:
                name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                where = "its array" if expected == 1 else f"its array {name!r}"
                if name in out:
                    raise InputError(label, f"{where} is given twice", "unreadable")
                if info.flag_bits & 0x1:
                    raise InputError(label, f"{where} is encrypted", "unreadable")
                if info.compress_type not in _METHODS:
                    raise InputError(label, f"{where} is compressed with zip method {info.compress_type}; an "
                                     f".npz's are {' or '.join(_METHODS.values())}", "unreadable")
                total += info.file_size
                if total > limit:
                    what = f"{where} is {info.file_size} bytes" if expected == 1 else f"its arrays are {total}+ bytes"
                    raise InputError(label, f"{what}, more than the {limit} a file read whole may have", "too_large")
                with z.open(info) as member:
                    out[name] = _read_npy(member, info.file_size, label)
            return out
    except _ZIP_ERRORS as exc:
        raise InputError(label, f"not a readable .npz ({type(exc).__name__}: {exc})", "unreadable") from None


def npz_arrays(data: bytes, label: str, limit: int = MAX_MEMBER_BYTES) -> dict[str, bytearray]:
    """The ``.npy`` bytes of every member of the ``.npz`` ``data``, by array name (the member's
    name less ``.npy``), each read as ``npz_member`` reads its one, and ``limit`` bytes in all;
    InputError (one line naming ``label`` and the array) as there, or for two members of one name."""
    arrays: dict[str, bytearray] = {}
    total = 0
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            for info in z.infolist():
                name = info.filename.removesuffix(".npy")
                if name in arrays:
                    raise InputError(label, f"array {name!r} is stored twice", "unreadable")
                total += info.file_size
                if total > limit:
                    raise InputError(label, f"its arrays are more than the {limit} bytes a file read whole may have",
                                     "too_large")
                arrays[name] = _member(z, info, f"{label}: array {name!r}", limit)
    except _ZIP_ERRORS as exc:
        raise InputError(label, f"not a readable .npz ({type(exc).__name__}: {exc})", "unreadable") from None
    return arrays


def _member(z: zipfile.ZipFile, info: zipfile.ZipInfo, label: str, limit: int) -> bytearray:
    """One member's ``.npy`` bytes, once its zip entry is one numpy writes and within ``limit``."""
    if info.flag_bits & 0x1:
        raise InputError(label, "its array is encrypted", "unreadable")
    if info.compress_type not in _METHODS:
        raise InputError(label, f"its array is compressed with zip method {info.compress_type}; an .npz's "
                         f"are {' or '.join(_METHODS.values())}", "unreadable")
    if info.file_size > limit:
        raise InputError(label, f"its array is {info.file_size} bytes, more than the {limit} a file read "
                         "whole may have", "too_large")
    with z.open(info) as member:
        return _read_npy(member, info.file_size, label)


def npy_view(data, label: str) -> np.ndarray:
    """A ``.npy`` held in memory as a read-only view of its bytes: the shape its header claims is
    checked against the bytes that are really there before anything is allocated; InputError
    (one line naming ``label``) otherwise."""
    try:
        _, dtype, shape, fortran, offset = read_npy_header(bytes(data[:_NPY_HEAD]))
    except (ValueError, EOFError, SyntaxError) as exc:
        raise InputError(label, f"not a readable .npy ({exc})", "unreadable") from None
    count = math.prod(shape)
    if offset + count * dtype.itemsize != len(data):
        raise InputError(label, f"the .npy header claims {shape} {dtype} ({count * dtype.itemsize} bytes) but "
                         f"{len(data) - offset} bytes follow it", "unreadable")
    return np.frombuffer(data, dtype, count, offset).reshape(shape, order="F" if fortran else "C")


def _read_npy(member, size: int, label: str) -> bytearray:
    """A member the zip declares ``size`` bytes (≤ the limit), inflated ``_CHUNK`` bytes at a time
    after its header's claim was checked against ``size``."""
    out = bytearray(member.read(_CHUNK))
    try:
        _, dtype, shape, _, offset = read_npy_header(bytes(out))
    except (ValueError, EOFError, SyntaxError) as exc:
        raise InputError(label, f"its array is not a readable .npy ({exc})", "unreadable") from None
    claimed = offset + math.prod(shape) * dtype.itemsize
    if claimed != size:
        raise InputError(label, f"its .npy header claims {shape} {dtype} ({claimed} bytes with the header) but the "
                         f"zip says the array is {size} bytes", "unreadable")
    while len(out) <= size:  # zipfile gives no more than the declared size; one read more checks its CRC
        chunk = member.read(_CHUNK)
        if not chunk:
            break
        out += chunk
    if len(out) != size:
        raise InputError(label, f"its array ends after {len(out)} of the {size} bytes the zip declares", "unreadable")
    return out
