"""Reading a model's predictions handed to fxh as ``.npy`` (never a pickle): ``fxh-eval
--predictions``, ``export --npy``, ``preview --npy``."""

from __future__ import annotations

import math
import os

import numpy as np

from .errors import DatasetError, InputError
from .io.archive import open_regular
from .shards import read_npy_header

_HEAD = 1 << 16  # the longest .npy header read: far more than any real array's


def read_prediction(file: str) -> np.ndarray:
    """A memory-mapped (T, ...) float array from a .npy; anything else is a DatasetError, one line.
    Opened as prepare opens its inputs (``open_regular``): a fifo, device, folder or link to one
    is refused before a byte is read, and the array maps the file that was checked."""
    try:
        f = open_regular(file)
    except InputError as exc:
        raise DatasetError(f"{file}: {exc.message}; a prediction is a .npy file") from None
    except OSError as exc:
        raise DatasetError(f"{file}: not a readable .npy array ({exc.strerror or exc})") from None
    with f:
        try:
            _, dtype, shape, fortran, offset = read_npy_header(f.read(_HEAD))
        except (ValueError, EOFError, SyntaxError) as exc:
            raise DatasetError(f"{file}: not a readable .npy array ({exc})") from None
        size, count = os.fstat(f.fileno()).st_size, math.prod(shape)
        if offset + count * dtype.itemsize > size:
            raise DatasetError(f"{file}: not a readable .npy array (its header claims {shape} {dtype}, "
                               f"{count * dtype.itemsize} bytes, but {size - offset} follow it)")
        if not np.issubdtype(dtype, np.floating) or len(shape) < 2:
            raise DatasetError(f"{file}: an array of {dtype} and shape {shape}, not (T, V·3) or (T, V, 3) floats")
        if count == 0:
            return np.zeros(shape, dtype)
        return np.memmap(f, dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C")


def check_values(file: str, pred: np.ndarray) -> None:
    """Refuse, in one line, values that are not finite once in float32 (fxh computes in float32:
    1e300 in a float64 file is as unusable as inf)."""
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(np.asarray(pred, np.float32)).all()
    if not finite:
        raise DatasetError(f"{file}: holds values that are not finite in float32 (NaN, inf, or beyond ±3.4e38)")
