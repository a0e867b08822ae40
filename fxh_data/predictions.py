"""Reading a model's predictions handed to fxh as ``.npy`` (never a pickle): ``fxh-eval
--predictions``, ``export --npy``, ``preview --npy``."""

from __future__ import annotations

import numpy as np

from .errors import DatasetError


def read_prediction(file: str) -> np.ndarray:
    """A memory-mapped (T, ...) float array from a .npy; anything else is a DatasetError, one line."""
    try:
        pred = np.load(file, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise DatasetError(f"{file}: not a readable .npy array ({exc})") from None
    if not np.issubdtype(pred.dtype, np.floating) or pred.ndim < 2:
        raise DatasetError(f"{file}: an array of {pred.dtype} and shape {pred.shape}, not (T, V·3) or (T, V, 3) "
                           "floats")
    return pred


def check_values(file: str, pred: np.ndarray) -> None:
    """Refuse, in one line, values that are not finite once in float32 (fxh computes in float32:
    1e300 in a float64 file is as unusable as inf)."""
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(np.asarray(pred, np.float32)).all()
    if not finite:
        raise DatasetError(f"{file}: holds values that are not finite in float32 (NaN, inf, or beyond ±3.4e38)")
