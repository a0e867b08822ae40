"""``fxh-eval``: metrics on a split, beside two baselines (the template alone; the training set's
mean offset per vertex), for fxh's own model or for any model's predictions saved as ``.npy``.

Metrics (``metrics``, docs/facts.md §6): MVE, LVE, FDD and FaceXHuBERT's mean face vertex error
(MFVE), each in the dataset's normalised units (named by its recipe: see ``RECIPE_UNITS``) and,
through the stored normalisation, in the dataset's raw units (its manifest's declared units: BIWI
millimetres, VOCASET metres, a table's --units; named by the result's ``units``),
keys ``mve`` and ``mve_raw`` and so on. Upstream computes the MFVE on the normalised vertices.

LVE and FDD need the lip and upper-face vertex lists of the topology: those the dataset recorded
(``prepare --regions``), else bundled for BIWI; ``regions`` overrides both, for any topology
(FLAME's are not redistributable); without them only MVE and the surface distance are computed.
The result says which were used (``regions``: given, dataset, biwi or None; ``region_lists``).

Every number starts as one value per sequence and method (``per_sequence`` rows); a split's MVE
and LVE pool them over all frames (weights: the frame counts), FDD and MFVE average them over the
sequences. A subject unseen in training is predicted once per training subject's conditioning,
and each sequence value is the mean over those, as upstream does.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fxh_data.animation import dataset_units
from fxh_data.assets import biwi_region, read_region
from fxh_data.corpora.biwi import BIWI_VERTICES
from fxh_data.errors import DatasetError
from fxh_data.normalize import normalise
from fxh_data.predictions import check_values, read_prediction
from fxh_data.reader import PreparedDataset, Sample

from . import metrics
from .modes import ALIGNED, FULL
from .surface import SurfaceDistance

METRICS = ("mve", "lve", "fdd", "mfve")
COLUMNS = tuple(m + units for m in METRICS for units in ("", "_raw"))  # normalised units, then raw
POOLED_OVER_FRAMES = ("mve", "lve")  # the others: the mean over sequences
ROW_KEYS = ("key", "subject", "frames", "method")  # then a per-sequence row's COLUMNS
MODEL, BASELINES = "model", ("template", "mean_offset")
UNITS = ("raw", "normalised")
# What the normalised columns are, per normalisation recipe (fxh_data.normalize)
RECIPE_UNITS = {
    "faceXhubert": "FaceXHuBERT's: per axis, the subject template's range",
    "isotropic": "the subject template's largest axis range",
    "codetalker": "unit surface area per frame: FaceFormer's and CodeTalker's BIWI LVE units",
    "none": "the raw units (no normalisation): CodeTalker's VOCASET LVE units",
}

# One prediction of a sequence: (T, V, 3) in normalised units and (T, V, 3) float64 in raw units
Candidate = tuple[np.ndarray, np.ndarray]
# A method: a sample → its predictions (several for a subject unseen in training)
Method = Callable[[Sample], list[Candidate]]


def predict_sample(model, audio: np.ndarray, frames: int, template: np.ndarray, condition: int,
                   emotion: int, intensity: int | None = None) -> np.ndarray:
    """(T, V, 3) float32 normalised prediction of a FaceXHuBERT ``model`` for one sample's audio
    (16 kHz), ``template`` (V, 3) normalised, ``condition`` a training subject's index, ``emotion``
    an index into ``model.cfg.emotions``, ``intensity`` one of ``model.cfg.intensities`` or None."""
    import torch

    from .facexhubert import emotion_input, one_hot

    device = next(model.parameters()).device
    with torch.no_grad():
        out = model(torch.from_numpy(np.array(audio, np.float32))[None].to(device), frames,
                    one_hot(condition, len(model.cfg.subjects)).to(device),
                    emotion_input(model.cfg.emotions, model.cfg.intensities, emotion, intensity).to(device),
                    torch.from_numpy(np.array(template, np.float32))[None].to(device))
    return out[0].cpu().numpy()


def model_emotion(cfg, label: str, intensity: int | None, what: str) -> int:
    """The index into ``cfg.emotions`` (a ``ModelConfig``'s) of the emotion ``label`` at
    ``intensity`` (None: none) of ``what``; ValueError (one line) for one the model was not trained with."""
    if label not in cfg.emotions:
        raise ValueError(f"{what}: emotion {label!r} is not one the model was trained with ({', '.join(cfg.emotions)})")
    if intensity is not None and intensity not in cfg.intensities:
        known = ", ".join(map(str, cfg.intensities)) or "none"
        raise ValueError(f"{what}: intensity {intensity} is not one the model was trained with ({known})")
    return cfg.emotions.index(label)


def read_regions(folder: str) -> tuple[np.ndarray, np.ndarray]:
    """(lip, upper-face) vertex indices of a topology from ``folder``'s lve.txt and fdd.txt."""
    return read_region(os.path.join(folder, "lve.txt")), read_region(os.path.join(folder, "fdd.txt"))


def mean_offset(ds: PreparedDataset, keys: list[str]) -> np.ndarray:
    """(V, 3) mean over all training frames of (frame − its subject's template), normalised units."""
    if not keys:
        raise ValueError("the train split is empty: there is no mean-offset baseline")
    total, n = None, 0
    for k in keys:
        s = ds[k]
        off = (np.asarray(s.vertices, np.float64) - s.template).sum(0)
        total = off if total is None else total + off
        n += s.vertices.shape[0]
    return (total / n).astype(np.float32)


def from_normalised(ds: PreparedDataset, s: Sample, pred: np.ndarray) -> Candidate:
    """A prediction in normalised units, mapped to raw units with the ground truth's statistics."""
    return pred, ds.to_raw(s.subject, pred, s.framestats)


def from_raw(ds: PreparedDataset, s: Sample, pred: np.ndarray) -> Candidate:
    """A prediction in raw units, mapped to normalised units with the ground truth's statistics."""
    raw = np.asarray(pred, np.float64)
    return normalise(raw, ds.stats(s.subject), s.framestats), raw


def model_predictor(model, ds: PreparedDataset, audio_context: str = ALIGNED) -> Method:
    """A FaceXHuBERT model as a method: conditioned on the sample's subject, or on each training
    subject in turn for a subject unseen in training; fed the audio the model was trained on
    (``audio_context``: the aligned span, or the whole recording)."""
    subjects = model.cfg.subjects

    def predict(s: Sample) -> list[Candidate]:
        audio = s.audio_full if audio_context == FULL else s.audio
        conditions = [subjects.index(s.subject)] if s.subject in subjects else range(len(subjects))
        emotion = model_emotion(model.cfg, ds.emotions[s.emotion], s.intensity, s.key)
        return [from_normalised(ds, s, predict_sample(model, audio, len(s.vertices), s.template, c, emotion,
                                                      s.intensity)) for c in conditions]
    return predict


def baseline_predictors(ds: PreparedDataset, preset: str | None) -> dict[str, Method]:
    """The template alone, and the template plus the training set's mean offset per vertex."""
    offset = mean_offset(ds, ds.split("train", preset))

    def still(s: Sample, face: np.ndarray) -> list[Candidate]:
        return [from_normalised(ds, s, np.repeat(face[None], len(s.vertices), 0))]
    return {"template": lambda s: still(s, s.template), "mean_offset": lambda s: still(s, s.template + offset)}


def _sequence_metrics(pred: Candidate, gt: Candidate, template: Candidate, lips: np.ndarray | None,
                      upper: np.ndarray | None) -> dict[str, float]:
    """Every metric but the surface distance for one prediction of one sequence, both units."""
    out = {}
    for suffix, p, g, tmpl in (("", pred[0], gt[0], template[0]), ("_raw", pred[1], gt[1], template[1])):
        out["mve" + suffix] = float(metrics.vertex_errors(p, g).mean())
        if lips is not None:
            out["lve" + suffix] = float(metrics.lve_per_frame(p, g, lips).mean())
            out["fdd" + suffix] = metrics.fdd(p, g, tmpl, upper)
    return out


def score(ds: PreparedDataset, split: str, preset: str | None, methods: dict[str, Method], surface: bool = True,
          progress: bool = True, regions: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Every metric of every method (name → predictor) on a split. ``regions``: (lip, upper-face)
    vertex indices; default: the dataset's recorded ones, else BIWI's on the BIWI topology, none
    otherwise. ``surface``: compute
    the mean face vertex error (exact, ``fxh_model.surface``). Returns the summary (``results``: method → metric →
    value) and the ``per_sequence`` rows (key, subject, frames, method, every metric)."""
    from fxh_data.progress import bar

    keys = ds.split(split, preset)
    if not keys:
        raise ValueError(f"the {split} split is empty")
    faces, n_vertices = ds.faces, ds.manifest["vertices"]
    given = regions is not None
    recorded = None if given else ds.regions
    regions = recorded if recorded is not None else regions
    bundled = regions is None and n_vertices == BIWI_VERTICES
    if bundled:
        regions = biwi_region("lve"), biwi_region("fdd")
    if regions is not None and max(int(r.max()) for r in regions) >= n_vertices:
        raise DatasetError(f"region vertex index {max(int(r.max()) for r in regions)} is beyond this topology's "
                           f"{n_vertices} vertices")
    lips, upper = regions if regions is not None else (None, None)
    hierarchy = None  # the topology's surface, made from the first ground-truth frame
    surface = surface and len(faces) > 0
    rows, frames = [], 0
    for key in bar(iterable=keys, desc=f"eval {split}", unit="seq", disable=not progress):
        s = ds[key]
        frames += len(s.vertices)
        gt = from_normalised(ds, s, np.asarray(s.vertices, np.float32))
        template = s.template, ds.template(s.subject, raw=True)
        preds = [(name, c) for name, predict in methods.items() for c in predict(s)]
        values = [_sequence_metrics(c, gt, template, lips, upper) for _, c in preds]
        if surface:  # all predictions of the sequence at once: each frame is fitted once for them all
            hierarchy = hierarchy or SurfaceDistance(gt[0][0], faces)
            for units, suffix in ((0, ""), (1, "_raw")):
                distances = metrics.mean_face_vertex_errors([c[units] for _, c in preds], gt[units], hierarchy)
                for v, d in zip(values, distances, strict=True):
                    v["mfve" + suffix] = d
        for name in methods:
            mine = [v for (n, _), v in zip(preds, values, strict=True) if n == name]
            rows.append({"key": key, "subject": s.subject, "frames": len(s.vertices), "method": name,
                         **{k: float(np.mean([v[k] for v in mine])) for k in COLUMNS if k in mine[0]}})
    recipe = ds.manifest["normalisation"]["recipe"]
    return {"split": split, "preset": preset or ds.manifest["default_split"], "sequences": len(keys),
            "frames": frames, "fps": ds.manifest["fps"], "vertices": n_vertices,
            "normalisation": recipe, "normalised_units": RECIPE_UNITS.get(recipe, recipe),
            "raw_units": dataset_units(ds.manifest),
            "regions": "biwi" if bundled else "given" if given else "dataset" if recorded is not None else None,
            "region_lists": _region_lists(ds, regions, recorded is not None),
            "surface": "exact" if surface else None,
            "results": {name: summarise([r for r in rows if r["method"] == name]) for name in methods},
            "per_sequence": rows}


def _region_lists(ds: PreparedDataset, regions: tuple[np.ndarray, np.ndarray] | None, recorded: bool) -> dict | None:
    """What the LVE and FDD regions used were: their vertex counts, and for the dataset's own the
    manifest's record of them (folder, indexing, each file and its sha256); None for none."""
    if regions is None:
        return None
    out: dict = {"lve_vertices": len(regions[0]), "fdd_vertices": len(regions[1])}
    if recorded:
        out["recorded"] = ds.manifest["regions"]
    return out


def summarise(rows: list[dict]) -> dict[str, float]:
    """One method's per-sequence rows → its split values (module docstring)."""
    frames = np.array([r["frames"] for r in rows], np.float64)
    out = {}
    for key in (k for k in COLUMNS if k in rows[0]):
        values = np.array([r[key] for r in rows])
        pooled = key.removesuffix("_raw") in POOLED_OVER_FRAMES
        out[key] = float((values * frames).sum() / frames.sum() if pooled else values.mean())
    return out


def evaluate(model, ds: PreparedDataset, split: str, preset: str | None = None, surface: bool = True,
             progress: bool = True, regions: tuple[np.ndarray, np.ndarray] | None = None,
             audio_context: str = ALIGNED) -> dict:
    """``score`` of a FaceXHuBERT model (method ``model``) and both baselines."""
    methods = {MODEL: model_predictor(model, ds, audio_context), **baseline_predictors(ds, preset)}
    return score(ds, split, preset, methods, surface, progress, regions)


# --- a trained run's checkpoint ---------------------------------------------------------------
def evaluate_checkpoint(checkpoint: str, ds: PreparedDataset, split: str, preset: str | None = None,
                        pointer: str | None = None, device: str = "auto", surface: bool = True, progress: bool = True,
                        regions: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """``evaluate`` of a trained run's checkpoint: a run directory (``pointer``: best or last;
    default best, else last), one of its checkpoint folders or the weights file in one; refused
    on a dataset unlike the training data. The output adds ``checkpoint``: {"path": the
    checkpoint's folder, "epoch", "pointers": the run's pointers that name it}."""
    from .checkpoint import check_fits, dataset_terms, load_run, pointers_naming, resolve, weights_metadata
    from .train import pick_device

    weights, run = resolve(checkpoint, pointer)
    model, config, _ = load_run(weights, pick_device(device))
    check_fits(dataset_terms(config["dataset"]), ds.manifest, checkpoint, ds.folder)
    r = evaluate(model, ds, split, preset, surface, progress, regions, config["train"].get("audio_context", ALIGNED))
    return {**r, "checkpoint": {"path": os.path.dirname(weights), "epoch": weights_metadata(weights).get("epoch"),
                                "pointers": pointers_naming(run, weights)}}


# --- any model's predictions --------------------------------------------------------------------
@dataclass
class PredictionFolder:
    """A folder of ``<key>.npy`` predictions, checked against a split: ``files`` key → path,
    ``ignored``: its .npy files that are no key of the split, ``cropped``: how many predictions
    were longer than their ground truth and are cut to it."""

    name: str
    path: str
    units: str
    files: dict[str, str]
    ignored: list[str] = field(default_factory=list)
    cropped: int = 0

    def describe(self) -> dict:
        return {"path": self.path, "units": self.units, "ignored": self.ignored, "cropped": self.cropped}


def open_predictions(ds: PreparedDataset, keys: list[str], name: str, path: str, units: str,
                     crop: bool) -> PredictionFolder:
    """Check a folder of predictions against the split's ``keys`` before anything is scored:
    every key has ``<key>.npy``, a finite float array of shape (T, V·3) or (T, V, 3) on the
    dataset's V vertices and the ground truth's T frames (more frames only with ``crop``).
    Anything else is a DatasetError, one line."""
    if units not in UNITS:
        raise ValueError(f"--units {units!r}: choose one of {', '.join(UNITS)}")
    if not os.path.isdir(path):
        raise DatasetError(f"{path}: not a folder of <key>.npy predictions")
    stems = {n[:-len(".npy")] for n in os.listdir(path) if n.endswith(".npy")}
    missing = [k for k in keys if k not in stems]
    if missing:
        more = f" nor for {len(missing) - 1} more of the split's {len(keys)} keys" if len(missing) > 1 else ""
        raise DatasetError(f"{path}: no prediction for {missing[0]} ({os.path.join(path, missing[0] + '.npy')}){more}")
    folder = PredictionFolder(name, path, units, {k: os.path.join(path, k + ".npy") for k in keys},
                              sorted(stems - set(keys)))
    n_vertices = ds.manifest["vertices"]
    for key, file in folder.files.items():
        pred = read_prediction(file)
        if pred.shape[1:] not in ((3 * n_vertices,), (n_vertices, 3)):
            raise DatasetError(f"{file}: shape {pred.shape} is not on the dataset's topology of {n_vertices} "
                               f"vertices: (T, {3 * n_vertices}) or (T, {n_vertices}, 3)")
        frames = ds[key].meta["frames"]
        if len(pred) < frames or (len(pred) > frames and not crop):
            raise DatasetError(f"{file}: {len(pred)} frames, but the ground truth has {frames}"
                               + (" (--crop cuts longer predictions to it)" if len(pred) > frames else ""))
        folder.cropped += len(pred) > frames
        check_values(file, pred[:frames])
    return folder


def folder_predictor(ds: PreparedDataset, folder: PredictionFolder) -> Method:
    convert = from_raw if folder.units == "raw" else from_normalised

    def predict(s: Sample) -> list[Candidate]:
        pred = read_prediction(folder.files[s.key])[:len(s.vertices)]  # cropped, if open_predictions let it
        return [convert(ds, s, np.array(pred).reshape(len(s.vertices), -1, 3))]
    return predict


def score_predictions(ds: PreparedDataset, split: str, preset: str | None, paths: list[str], units: str,
                      crop: bool = False, surface: bool = True, progress: bool = True,
                      regions: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """``score`` of folders of ``<key>.npy`` predictions (methods named after the folders) and
    both baselines, with exactly the code that scores fxh's model. ``units``: raw or normalised,
    the predictions' (all folders'). The output adds ``predictions``: name → {path, units,
    ignored, cropped}."""
    keys = ds.split(split, preset)
    folders = [open_predictions(ds, keys, name, p, units, crop)
               for name, p in zip(_method_names(paths), paths, strict=True)]
    methods = {f.name: folder_predictor(ds, f) for f in folders}
    r = score(ds, split, preset, {**methods, **baseline_predictors(ds, preset)}, surface, progress, regions)
    r["predictions"] = {f.name: f.describe() for f in folders}
    return r


def _method_names(paths: list[str]) -> list[str]:
    """The folders' own names, or the paths as typed where two would share one (or a baseline's)."""
    for names in ([os.path.basename(os.path.normpath(p)) for p in paths], list(paths)):
        if len(set(names) | set(BASELINES)) == len(names) + len(BASELINES):
            return names
    raise ValueError(f"prediction folders {', '.join(paths)}: two share a name, or one is named like a baseline "
                     f"({', '.join(BASELINES)})")


def write_csv(path: str, result: dict) -> None:
    """The per-sequence rows of ``score``'s result as CSV, atomically: key, subject, frames,
    method, then every metric computed (normalised units, then ``_raw``)."""
    import csv
    import io

    from fxh_data.io.atomic import write_bytes

    rows = result["per_sequence"]
    columns = [*ROW_KEYS, *(k for k in COLUMNS if k in rows[0])]
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_bytes(path, text.getvalue().encode())
