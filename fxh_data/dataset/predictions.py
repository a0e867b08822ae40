"""Reading a model's predictions handed to fxh as ``.npy`` (never a pickle): ``fxh-eval
--predictions``, ``export --npy``, ``preview --npy``."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from fxh_data.dataset.records import SampleRecord
from fxh_data.dataset.shards import read_npy_header
from fxh_data.errors import DatasetError, InputError
from fxh_data.io.archive import open_regular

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


# --- the peers' file names (docs/facts.md §10) ----------------------------------------------------
FXH, FACEFORMER, CODETALKER, FACEXHUBERT = "fxh", "faceformer", "codetalker", "faceXhubert"
AUTO = "auto"  # the one naming under which the folder's names are the split's samples
NAMINGS = (AUTO, FXH, FACEFORMER, CODETALKER, FACEXHUBERT)
CONDITION = "_condition_"  # FaceFormer main.py, CodeTalker main/test_pred.py, FaceXHuBERT main.py
PREDICT_CONDITION = "_Condition_"  # FaceXHuBERT predict.py
PREDICT_EMOTIONS = ("emotional", "neutral")  # FaceXHuBERT predict.py's label of its --emotion 1 / 0
CUT = "_cut"  # BIWI's audio stems, <S>_<seq>_cut.wav, a wav predict.py may have been given
NPY = ".npy"


@dataclass(frozen=True)
class Named:
    """A prediction file read by its name: the sample's ``key``, the training subject it was
    conditioned on (None: fxh's names carry none) and its ``file`` name in the folder."""

    key: str
    condition: str | None
    file: str


def _stems(record: SampleRecord, naming: str, predict: bool = False) -> list[str]:
    """The stems a naming gives the sample of a manifest ``record`` (its subject, sequence,
    sentence); ``predict``: FaceXHuBERT predict.py's, the stem of whichever wav it was given."""
    subject, sequence, sentence = record.subject, record.sequence, record.sentence
    own = f"{subject}_{sequence}"  # the trainers' wav stem: BIWI F2_e37, VOCASET <subject>_sentence01
    key = [f"{subject}_{sentence:02d}"] if sentence is not None else []  # FaceXHuBERT's: eNN → NN + 40
    if naming == FXH:
        return [record.key]
    if naming in (FACEFORMER, CODETALKER):
        return [own]
    return [*key, own, own + CUT] if predict else key


def _split_name(name: str, naming: str) -> tuple[str, str | None, str | None] | None:
    """(stem, subject or None, condition or None) of a ``.npy`` file name under ``naming``, None
    where the name is not of that naming's form."""
    if not name.endswith(NPY):
        return None
    name = name[:-len(NPY)]
    if naming == FXH:
        return name, None, None
    if naming == FACEXHUBERT and PREDICT_CONDITION in name:  # <stem>_<emotion>_<subject>_Condition_<c>
        head, _, condition = name.rpartition(PREDICT_CONDITION)
        for emotion in PREDICT_EMOTIONS:
            stem, mark, subject = head.rpartition(f"_{emotion}_")
            if mark and stem and subject and condition:
                return stem, subject, condition
        return None
    stem, mark, condition = name.rpartition(CONDITION)
    return (stem, None, condition) if mark and stem and condition else None


def expected_name(record: SampleRecord, naming: str) -> str:
    """The file name ``naming`` gives a sample conditioned on its own subject (what a folder lacks)."""
    subject, stems = record.subject, _stems(record, naming)
    if naming == FXH:
        return stems[0] + NPY
    if not stems:  # FaceXHuBERT's main.py names sentences only: its predict.py names anything
        return f"{_stems(record, naming, True)[0]}_{PREDICT_EMOTIONS[0]}_{subject}{PREDICT_CONDITION}{subject}{NPY}"
    return f"{stems[0]}{CONDITION}{subject}{NPY}"


def resolve_names(folder: str, names: list[str], records: list[SampleRecord], naming: str) -> dict[str, Named]:
    """The files among ``names`` (of ``folder``) that ``naming`` names after a sample of ``records``
    (manifest records of the split), file name → Named; the rest (a predict.py name of another
    subject's face among them) are not the split's. A name that would be two samples is a
    DatasetError, one line."""
    # main.py's names, predict.py's
    owners: tuple[dict[str, list[SampleRecord]], dict[str, list[SampleRecord]]] = ({}, {})
    for r in records:
        for predict, table in enumerate(owners):
            for stem in dict.fromkeys(_stems(r, naming, bool(predict))):
                table.setdefault(stem, []).append(r)
    out = {}
    for name in names:
        parts = _split_name(name, naming)
        table = owners[parts is not None and parts[1] is not None]
        if parts is None or parts[0] not in table:
            continue
        stem, subject, condition = parts
        owner = table[stem]
        if len(owner) > 1:
            raise DatasetError(f"{os.path.join(folder, name)}: under the {naming} naming {stem} names "
                               f"{' and '.join(r['key'] for r in owner)}; rename it")
        if subject is not None and subject != owner[0].subject:
            continue  # predict.py named another subject's face: not this sample's prediction
        out[name] = Named(owner[0].key, condition, name)
    return out


def detect_naming(folder: str, names: list[str], records: list[SampleRecord]) -> tuple[str, dict[str, Named]]:
    """``auto``: the naming under which most of the folder's ``.npy`` files are samples of the
    split (ties: fxh, then faceformer, then faceXhubert, which then name the same files alike),
    and its resolution. A folder of none, or mixing namings (files that only another naming
    reads), is a DatasetError, one line. ``records``: at least one."""
    found = {n: resolve_names(folder, names, records, n) for n in (FXH, FACEFORMER, FACEXHUBERT)}
    ranked = sorted((n for n in found if found[n]), key=lambda n: -len(found[n]))  # stable: ties keep order
    if not ranked:
        raise DatasetError(f"{folder}: no .npy file is named after a sample of the split as fxh names them "
                           f"({expected_name(records[0], FXH)}), nor as FaceFormer/CodeTalker "
                           f"({expected_name(records[0], FACEFORMER)}) or FaceXHuBERT "
                           f"({expected_name(records[0], FACEXHUBERT)}) do")
    best = ranked[0]
    for other in ranked[1:]:
        extra = sorted(set(found[other]) - set(found[best]))
        if extra:
            raise DatasetError(f"{folder}: mixes {best} names ({next(iter(found[best]))}) and {other} names "
                               f"({extra[0]}); give --naming, or keep one model's files in a folder")
    return best, found[best]


def frame_view(file: str, pred: np.ndarray, n_vertices: int) -> np.ndarray:
    """A (T, V, 3) view of a prediction saved (T, V, 3), (T, V·3) (the trainers' squeezed output)
    or unsqueezed (1, T, V·3); any other shape is a DatasetError, one line."""
    if pred.ndim == 3 and pred.shape[0] == 1 and pred.shape[2] == 3 * n_vertices:
        pred = pred[0]
    if pred.shape[1:] not in ((3 * n_vertices,), (n_vertices, 3)):
        raise DatasetError(f"{file}: shape {pred.shape} is not on the dataset's topology of {n_vertices} vertices: "
                           f"(T, {3 * n_vertices}), (T, {n_vertices}, 3) or (1, T, {3 * n_vertices})")
    return pred.reshape(len(pred), n_vertices, 3)
