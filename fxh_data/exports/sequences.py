"""The one sequence ``fxh-data export`` (point caches, meshes, textures) and ``fxh-data preview``
show: a sample's ground truth, a model's prediction, or both, in the corpus' raw units; and the
checks on the files they write."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from fxh_data.dataset.predictions import check_values, read_prediction
from fxh_data.dataset.reader import PreparedDataset, Sample
from fxh_data.errors import UsageError


@dataclass(frozen=True)
class Shown:
    """``subject``: whose template is the rest mesh / frames the camera; ``sample`` (None without
    a key); ``truth``: its (T, V, 3) float64 frames, raw units (None without a key);
    ``prediction``: (T, V, 3) float raw-unit frames, memory-mapped (None without a .npy). For a
    dataset of weights or parameters both are (T, C), in the order of its channels."""

    subject: str
    sample: Sample | None
    truth: np.ndarray | None
    prediction: np.ndarray | None


def shown(ds: PreparedDataset, key: str | None = None, npy: str | None = None, subject: str | None = None) -> Shown:
    """The sample ``key`` and/or the prediction ``npy`` (fxh-predict's output, on the dataset's
    topology and, with a key, of its frame count); ``subject`` default: the sample's, else the
    dataset's first. Anything that does not fit is a ValueError or DatasetError, one line."""
    sample = truth = prediction = None
    if key:
        if key not in ds:
            raise UsageError(f"no sample {key!r} in {ds.folder}")
        sample = ds[key]
        subject = subject or sample.subject
        truth = (ds.to_raw(sample.subject, sample.vertices, sample.framestats) if sample.motion is None
                 else np.asarray(sample.motion, np.float64))
    if npy:
        prediction = read_prediction(npy)
        motion = ds.manifest.motion
        frame = (motion.vertices, 3) if motion.is_vertices else (motion.width,)
        if prediction.shape[1:] != frame:
            raise UsageError(f"{npy}: shape {prediction.shape}, expected (T, {', '.join(map(str, frame))})")
        check_values(npy, prediction)
        if truth is not None and len(prediction) != len(truth):
            raise UsageError(f"{npy}: {len(prediction)} frames, but {key} has {len(truth)}")
    subject = subject or ds.subjects[0]
    if subject not in ds.subjects:
        raise UsageError(f"no template for subject {subject!r}")
    return Shown(subject, sample, truth, prediction)


def file_named(out: str, extension: str) -> str:
    """``out`` with ``.extension`` appended where it is missing; a folder is refused (a file is
    written, not something beside the folder)."""
    if os.path.isdir(out):
        raise UsageError(f"{out}: is a folder; -o names the file to write (.{extension} is appended if missing)")
    return out if out.lower().endswith(f".{extension}") else f"{out}.{extension}"


def check_outputs(ds: PreparedDataset, paths: tuple[str, ...], force: bool, inputs: tuple[str | None, ...]) -> None:
    """Each output file is new (or ``force``), outside the dataset's folder and none of ``inputs``
    (the .npy, the recording read)."""
    from fxh_data.io.outdir import check_new_file

    for path in paths:
        check_new_file(path, force, (ds.folder, *(i or "" for i in inputs)))
