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

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fxh_data.assets import biwi_region, read_region
from fxh_data.corpora.biwi import BIWI_VERTICES
from fxh_data.dataset.predictions import (
    AUTO,
    FXH,
    NAMINGS,
    NPY,
    check_values,
    detect_naming,
    expected_name,
    frame_view,
    read_prediction,
    resolve_names,
)
from fxh_data.dataset.reader import PreparedDataset, Sample
from fxh_data.errors import DatasetError, UsageError
from fxh_data.exports.animation import dataset_units
from fxh_data.prepare.normalize import normalise
from fxh_model.evaluation import metrics
from fxh_model.evaluation.channels import rig_decoding
from fxh_model.evaluation.surface import SurfaceDistance
from fxh_model.modes import ALIGNED, FULL

METRICS = ("mve", "lve", "fdd", "mfve")
COLUMNS = tuple(m + units for m in METRICS for units in ("", "_raw"))  # normalised units, then raw
POOLED_OVER_FRAMES = ("mve", "lve")  # the others: the mean over sequences
ROW_KEYS = ("key", "subject", "frames", "method")  # then a per-sequence row's COLUMNS
MODEL, BASELINES = "model", ("template", "mean_offset")
UNITS = ("raw", "normalised")
NATIVE = "channels"  # a weights or parameters dataset's units: the channels' own (no normalisation)
# What the normalised columns are, per normalisation recipe (fxh_data.prepare.normalize)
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

    from fxh_model.network.facexhubert import emotion_input, one_hot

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
        raise UsageError(f"{what}: emotion {label!r} is not one the model was trained with ({', '.join(cfg.emotions)})")
    if intensity is not None and intensity not in cfg.intensities:
        known = ", ".join(map(str, cfg.intensities)) or "none"
        raise UsageError(f"{what}: intensity {intensity} is not one the model was trained with ({known})")
    return cfg.emotions.index(label)


def read_regions(folder: str) -> tuple[np.ndarray, np.ndarray]:
    """(lip, upper-face) vertex indices of a topology from ``folder``'s lve.txt and fdd.txt."""
    return read_region(os.path.join(folder, "lve.txt")), read_region(os.path.join(folder, "fdd.txt"))


def mean_offset(ds: PreparedDataset, keys: list[str]) -> np.ndarray:
    """(V, 3) mean over all training frames of (frame − its subject's template), normalised units."""
    if not keys:
        raise UsageError("the train split is empty: there is no mean-offset baseline")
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


def _still(ds: PreparedDataset, s: Sample, face: np.ndarray) -> list[Candidate]:
    """``face`` (V, 3), normalised, held for every frame of ``s``."""
    return [from_normalised(ds, s, np.repeat(face[None], len(s.vertices), 0))]


def baseline_template(ds: PreparedDataset) -> Method:
    """The template alone."""
    return lambda s: _still(ds, s, s.template)


def baseline_predictors(ds: PreparedDataset, preset: str | None) -> dict[str, Method]:
    """The template alone, and the template plus the training set's mean offset per vertex."""
    offset = mean_offset(ds, ds.split("train", preset))
    return {"template": baseline_template(ds), "mean_offset": lambda s: _still(ds, s, s.template + offset)}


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
    otherwise. ``surface``: compute the mean face vertex error (exact,
    ``fxh_model.evaluation.surface``). Returns the summary (``results``: method → metric → value)
    and the ``per_sequence`` rows (key, subject, frames, method, every metric)."""
    from fxh_data.progress import bar

    keys = ds.split(split, preset)
    if not keys:
        raise UsageError(f"the {split} split is empty")
    faces, n_vertices = ds.faces, ds.manifest.vertices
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
    recipe = ds.manifest.normalisation.recipe
    return {"split": split, "preset": preset or ds.manifest.default_split, "sequences": len(keys),
            "frames": frames, "fps": ds.manifest.fps, "vertices": n_vertices,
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
        out["recorded"] = ds.manifest.regions.to_json()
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
    """``score`` of a FaceXHuBERT model (method ``model``) and both baselines (``left_out``: the
    mean offset of a dataset without training sequences, and why)."""
    missing = left_out(ds, preset)  # a test-only dataset: the template baseline alone
    baselines = {"template": baseline_template(ds)} if missing else baseline_predictors(ds, preset)
    methods = {MODEL: model_predictor(model, ds, audio_context), **baselines}
    return {**score(ds, split, preset, methods, surface, progress, regions), "left_out": missing}


def evaluate_channels(model, ds: PreparedDataset, split: str, preset: str | None = None, progress: bool = True,
                      decoding=None, audio_context: str = ALIGNED) -> dict:
    """``channels.score_channels`` of a weights or parameters model (method ``model``) and both
    baselines (``left_out`` as ``evaluate``'s); ``decoding``: a ``channels.RigDecoding`` or None."""
    from fxh_model.evaluation.channels import channel_baselines, model_channels, score_channels

    missing = left_out(ds, preset)
    methods = {MODEL: model_channels(model, ds, audio_context), **channel_baselines(ds, preset, not missing)}
    return {**score_channels(ds, split, preset, methods, progress, decoding), "left_out": missing}


# --- a trained run's checkpoint ---------------------------------------------------------------
def evaluate_checkpoint(checkpoint: str, ds: PreparedDataset, split: str, preset: str | None = None,
                        pointer: str | None = None, device: str = "auto", surface: bool = True, progress: bool = True,
                        regions: tuple[np.ndarray, np.ndarray] | None = None, rig=None) -> dict:
    """``evaluate`` of a trained run's checkpoint: a run directory (``pointer``: best or last;
    default best, else last), one of its checkpoint folders or the weights file in one; refused
    on a dataset unlike the training data; a weights or parameters model's ``evaluate_channels``
    (``rig``: a ``fxh_data.motion.rig.Rig`` to decode through, ``regions`` then on its topology).
    The output adds ``checkpoint``: {"path": the checkpoint's folder, "epoch", "pointers": the
    run's pointers that name it}."""
    from fxh_model.checkpoint import check_fits, dataset_terms, load_run, pointers_naming, resolve, weights_metadata
    from fxh_model.device import pick_device

    weights, run = resolve(checkpoint, pointer)
    model, config, _ = load_run(weights, pick_device(device))
    check_fits(dataset_terms(config["dataset"]), ds.manifest, checkpoint, ds.folder)
    audio_context = config["train"].get("audio_context", ALIGNED)
    decoding = rig_decoding(ds.manifest.motion, rig, regions)
    if model.cfg.motion is not None:
        r = evaluate_channels(model, ds, split, preset, progress, decoding, audio_context)
    else:
        r = evaluate(model, ds, split, preset, surface, progress, regions, audio_context)
    return {**r, "checkpoint": {"path": os.path.dirname(weights), "epoch": weights_metadata(weights).get("epoch"),
                                "pointers": pointers_naming(run, weights)}}


# --- any model's predictions --------------------------------------------------------------------
OWN, ALL = "own", "all"  # --condition: CodeTalker's Test-A rule (the default); every condition, averaged
CROP_RULES = {True: "predictions longer than the ground truth cut to its length (CodeTalker main/cal_metric.py)",
              False: "none: each prediction has its ground truth's frame count"}


def condition_rule(condition: str, naming: str) -> str:
    """How a folder's condition is picked for each sample, as the table and --json state it."""
    if naming == FXH:
        return "none: fxh's names carry no condition"
    if condition == OWN:
        return "the sample's own subject, else its only one (CodeTalker main/cal_metric.py, Test-A)"
    if condition == ALL:
        return "every condition in the folder scored, each sequence's metrics averaged over them (--condition all)"
    return f"{condition} for every sample (--condition {condition})"


@dataclass
class PredictionFolder:
    """A folder of predictions, checked against a split: ``files`` key → the files scored for it
    (one per condition picked), ``naming`` the naming its names were read with, ``condition``
    the rule that picked them (``condition_rule``) and ``conditions`` key → the conditions
    scored, ``crop`` whether longer predictions are cut; ``ignored``: its .npy files (stems)
    that are no sample of the split, ``unscored``: those of a sample whose condition the rule did
    not pick, ``cropped``: how many predictions were longer than their ground truth and are cut."""

    name: str
    path: str
    units: str
    files: dict[str, list[str]]
    ignored: list[str] = field(default_factory=list)
    cropped: int = 0
    naming: str = FXH
    condition: str = ""
    conditions: dict[str, list[str]] = field(default_factory=dict)
    unscored: list[str] = field(default_factory=list)
    crop: bool = False

    def describe(self) -> dict:
        return {"path": self.path, "units": self.units, "ignored": self.ignored, "cropped": self.cropped,
                "naming": self.naming, "condition": self.condition, "crop": CROP_RULES[self.crop],
                "conditions": self.conditions, "unscored": self.unscored}


def _pick_conditions(path: str, key: str, subject: str, have: dict[str | None, str], condition: str,
                     naming: str) -> list[str | None]:
    """The conditions of ``key``'s files ``have`` (condition → file name) that ``condition`` picks."""
    if naming == FXH:
        return [None]
    if condition == ALL:
        return sorted(have)
    if condition == OWN:
        if subject in have or len(have) == 1:
            return [subject if subject in have else next(iter(have))]
        raise DatasetError(f"{path}: {key} has predictions conditioned on {', '.join(sorted(have))}, none on its own "
                           f"subject {subject}: choose one with --condition, or --condition all to average them")
    if condition not in have:
        raise DatasetError(f"{path}: no prediction of {key} conditioned on {condition}; it has "
                           f"{', '.join(sorted(have))}")
    return [condition]


def open_predictions(ds: PreparedDataset, keys: list[str], name: str, path: str, units: str,
                     crop: bool, naming: str = AUTO, condition: str = OWN,
                     view: Callable[[str], np.ndarray] | None = None) -> PredictionFolder:
    """Check a folder of predictions against the split's ``keys`` before anything is scored: the
    folder's names read under ``naming`` (``auto``: the one they follow, docs/facts.md §10), a
    file for every key in the condition(s) ``condition`` picks (own, all or a subject), each a
    finite float array of shape (T, V·3), (T, V, 3) or (1, T, V·3) on the dataset's V vertices
    and the ground truth's T frames (more frames cut with ``crop``, and always under a peer's
    naming, as its metric script does). ``view``: a file → its (T, …) array as scored, instead of
    the vertex shapes (a channel dataset's: ``channels.prediction_view``). Anything else is a
    DatasetError, one line."""
    if units not in UNITS and not (units == NATIVE and view is not None):
        raise UsageError(f"--units {units!r}: choose one of {', '.join(UNITS)}")
    if naming not in NAMINGS:
        raise UsageError(f"--naming {naming!r}: choose one of {', '.join(NAMINGS)}")
    if not os.path.isdir(path):
        raise DatasetError(f"{path}: not a folder of .npy predictions")
    records = {r.key: r for r in ds.records}
    names = sorted(n for n in os.listdir(path) if n.endswith(NPY))
    split_records = [records[k] for k in keys]
    if naming == AUTO:
        naming, named = detect_naming(path, names, split_records)
    else:
        named = resolve_names(path, names, split_records, naming)
    by_key: dict[str, dict[str | None, str]] = {}
    for n in named.values():
        have = by_key.setdefault(n.key, {})
        if n.condition in have:
            what = f"{n.key} conditioned on {n.condition}" if n.condition else n.key
            raise DatasetError(f"{path}: {have[n.condition]} and {n.file} are both {what}; keep one")
        have[n.condition] = n.file
    missing = [k for k in keys if k not in by_key]
    if missing:
        more = f" nor for {len(missing) - 1} more of the split's {len(keys)} keys" if len(missing) > 1 else ""
        named_as = "" if naming == FXH else f", as {naming} names it"
        raise DatasetError(f"{path}: no prediction for {missing[0]} "
                           f"({os.path.join(path, expected_name(records[missing[0]], naming))}{named_as}){more}")
    crop = crop or naming != FXH
    folder = PredictionFolder(name, path, units, {}, sorted(n[:-len(NPY)] for n in names if n not in named),
                              naming=naming, condition=condition_rule(condition, naming), crop=crop)
    n_vertices = ds.manifest.vertices
    view = view or (lambda file: frame_view(file, read_prediction(file), n_vertices))
    for key in keys:
        have = by_key[key]
        picked = _pick_conditions(path, key, records[key].subject, have, condition, naming)
        folder.files[key] = [os.path.join(path, have[c]) for c in picked]
        if naming != FXH:
            folder.conditions[key] = picked
        folder.unscored += [have[c] for c in have if c not in picked]
        frames = ds[key].meta.frames  # the sample opened (its shard checked) before anything is scored
        for file in folder.files[key]:
            pred = view(file)
            if len(pred) < frames or (len(pred) > frames and not crop):
                raise DatasetError(f"{file}: {len(pred)} frames, but the ground truth has {frames}"
                                   + (" (--crop cuts longer predictions to it)" if len(pred) > frames else ""))
            folder.cropped += len(pred) > frames
            check_values(file, pred[:frames])
    folder.unscored.sort()
    return folder


def folder_predictor(ds: PreparedDataset, folder: PredictionFolder) -> Method:
    convert = from_raw if folder.units == "raw" else from_normalised
    n_vertices = ds.manifest.vertices

    def predict(s: Sample) -> list[Candidate]:
        return [convert(ds, s, np.array(frame_view(f, read_prediction(f), n_vertices)[:len(s.vertices)]))
                for f in folder.files[s.key]]  # cropped, if open_predictions let it
    return predict


def left_out(ds: PreparedDataset, preset: str | None) -> dict[str, str]:
    """Baselines a dataset cannot give, and why: the mean offset of a dataset holding no
    training sequence of the preset (a protocol's test sequences only, as scoring someone's
    released outputs needs)."""
    if ds.split("train", preset):
        return {}
    return {"mean_offset": f"the {preset or ds.manifest.default_split}:train split holds no sequence in this "
                           "dataset, so there is no training set to take a mean offset from"}


def score_predictions(ds: PreparedDataset, split: str, preset: str | None, paths: list[str], units: str,
                      crop: bool = False, surface: bool = True, progress: bool = True,
                      regions: tuple[np.ndarray, np.ndarray] | None = None, naming: str = AUTO,
                      condition: str = OWN, rig=None) -> dict:
    """``score`` of folders of predictions (methods named after the folders; files named as
    ``naming`` names them, conditions picked by ``condition``: ``open_predictions``) and the
    baselines (the mean offset left out of a dataset without training sequences: ``left_out``),
    with exactly the code that scores fxh's model. ``units``: raw or normalised, the
    predictions' (all folders'). The output adds ``predictions``: name → {path, units, naming,
    condition, crop, conditions, ignored, unscored, cropped}, ``left_out``: baseline → why,
    and ``protocol``: recipe, units, regions, split, and per folder naming, condition rule and crop.
    On a weights or parameters dataset: ``channels.score_channels`` of (T, C) files matched to the
    dataset's channels by their sidecars' names (``channels.prediction_view``; ``units`` need not be
    given: the channels have their own), ``rig`` and ``regions`` as ``evaluate_checkpoint``'s."""
    keys = ds.split(split, preset)
    if not keys:
        raise UsageError(f"the {split} split is empty")
    motion = ds.manifest.motion
    decoding = rig_decoding(motion, rig, regions)
    if motion.is_vertices:
        view = None
    else:
        from fxh_model.evaluation.channels import prediction_view

        units = units or NATIVE
        view = functools.partial(prediction_view, motion=motion)
    folders = [open_predictions(ds, keys, name, p, units, crop, naming, condition, view)
               for name, p in zip(_method_names(paths), paths, strict=True)]
    missing = left_out(ds, preset)
    if motion.is_vertices:
        methods = {f.name: folder_predictor(ds, f) for f in folders}
        baselines = {"template": baseline_template(ds)} if missing else baseline_predictors(ds, preset)
        r = score(ds, split, preset, {**methods, **baselines}, surface, progress, regions)
    else:
        from fxh_model.evaluation.channels import channel_baselines, score_channels

        methods = {f.name: (lambda s, f=f: [np.array(view(p)[:len(s.motion)]) for p in f.files[s.key]])
                   for f in folders}  # cropped, if open_predictions let it
        r = score_channels(ds, split, preset, {**methods, **channel_baselines(ds, preset, not missing)}, progress,
                           decoding)
        r["regions"] = None if decoding is None or decoding.regions is None else "given"
    r["predictions"] = {f.name: f.describe() for f in folders}
    r["left_out"] = missing
    r["protocol"] = {"recipe": r.get("normalisation", NATIVE), "units": units, "regions": r["regions"],
                     "split": f"{r['preset']}:{split}", "naming": {f.name: f.naming for f in folders},
                     "condition": {f.name: f.condition for f in folders},
                     "crop": {f.name: CROP_RULES[f.crop] for f in folders}}
    return r


def _method_names(paths: list[str]) -> list[str]:
    """The folders' own names, or the paths as typed where two would share one (or a baseline's)."""
    for names in ([os.path.basename(os.path.normpath(p)) for p in paths], list(paths)):
        if len(set(names) | set(BASELINES)) == len(names) + len(BASELINES):
            return names
    raise UsageError(f"prediction folders {', '.join(paths)}: two share a name, or one is named like a baseline "
                     f"({', '.join(BASELINES)})")


def write_csv(path: str, result: dict) -> None:
    """The per-sequence rows of ``score``'s result as CSV, atomically: key, subject, frames,
    method, then every metric computed (normalised units, then ``_raw``; a channel dataset's
    ``channels.score_channels`` rows: mae, rmse and the vertex metrics after decoding)."""
    import csv
    import io

    from fxh_data.io.atomic import write_bytes

    rows = result["per_sequence"]
    columns = [*ROW_KEYS, *(k for k in rows[0] if k not in ROW_KEYS)]
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_bytes(path, text.getvalue().encode())
