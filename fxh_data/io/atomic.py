"""Atomic file writes: a temporary name in the same folder, fsync, then rename."""

from __future__ import annotations

import contextlib
import io
import json
import os
import zipfile
from collections.abc import Iterator

import numpy as np


def temporary_name(path: str) -> str:
    """Where ``path`` is written before its rename: hidden, in the same folder (so the rename is
    atomic), unique to this process (two processes never share a temporary file)."""
    return os.path.join(os.path.dirname(path) or ".", f".{os.path.basename(path)}.{os.getpid()}.partial")


@contextlib.contextmanager
def replacing(path: str, suffix: str = "") -> Iterator[str]:
    """The temporary name to write ``path`` under (``temporary_name`` + ``suffix``, for writers
    that want one): renamed to ``path`` when the block ends, removed when it raises (an error or
    an interruption), so that ``path`` is then as it was. The folders ``path`` lies in are made
    where they are missing: fxh's one rule for every file it writes (a command checks the path
    first, ``fxh_data.io.outdir.check_new_file``, so nothing is refused after the work)."""
    tmp = temporary_name(path) + suffix
    os.makedirs(os.path.dirname(tmp), exist_ok=True)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_bytes(path: str, data: bytes, durable: bool = True) -> None:
    """Write under a temporary name, then rename. ``durable``: fsync before the rename (callers
    that fsync a batch of files themselves pass False)."""
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        if durable:
            f.flush()
            os.fsync(f.fileno())


def dumps_json(obj) -> bytes:
    """Deterministic JSON: sorted keys, fixed separators, UTF-8, trailing newline."""
    return (json.dumps(obj, sort_keys=True, indent=1, ensure_ascii=False, allow_nan=False) + "\n").encode()


def write_json(path: str, obj) -> None:
    write_bytes(path, dumps_json(obj))


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An uncompressed ``.npz`` with fixed timestamps (``np.savez`` stamps the current time, which
    would make reruns differ). Readable by ``np.load(..., allow_pickle=False)``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()
