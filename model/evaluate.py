"""``fxh-eval``: metrics on a split, beside two baselines (the template alone; the training set's
mean offset per vertex). Metrics in normalised units and, through the stored normalisation, in
the corpus' raw units (BIWI: millimetres; VOCASET: metres).

LVE and FDD need the lip and upper-face vertex lists of the topology: bundled for BIWI, given
with ``regions`` for any other (FLAME's are not redistributable); without them only MVE and the
surface distance are computed."""

from __future__ import annotations

import numpy as np
import torch

from fxh_data.assets import biwi_region
from fxh_data.errors import DatasetError
from fxh_data.reader import PreparedDataset

from . import metrics
from .facexhubert import FaceXHuBERT, one_hot


def predict_sample(model: FaceXHuBERT, audio: np.ndarray, frames: int, template: np.ndarray, condition: int,
                   emotion: int) -> np.ndarray:
    """(T, V, 3) float32 normalised prediction for one sample's audio."""
    device = next(model.parameters()).device
    with torch.no_grad():
        out = model(torch.from_numpy(np.array(audio, np.float32))[None].to(device), frames,
                    one_hot(condition, len(model.cfg.subjects)).to(device), one_hot(emotion, 2).to(device),
                    torch.from_numpy(np.array(template, np.float32))[None].to(device))
    return out[0].cpu().numpy()


def mean_offset(ds: PreparedDataset, keys: list[str]) -> np.ndarray:
    """(V, 3) mean over all training frames of (frame − its subject's template), normalised units."""
    total, n = None, 0
    for k in keys:
        s = ds[k]
        off = (np.asarray(s.vertices, np.float64) - s.template).sum(0)
        total = off if total is None else total + off
        n += s.vertices.shape[0]
    return (total / n).astype(np.float32)


BIWI_VERTICES = 23370


def evaluate(model: FaceXHuBERT, ds: PreparedDataset, split: str, preset: str | None = None,
             surface: bool = True, progress: bool = True,
             regions: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Metrics of the model and both baselines on a split. Unseen subjects are conditioned on
    every training subject in turn and their metrics averaged, as upstream does. ``regions``:
    (lip, upper-face) vertex indices; default: BIWI's on the BIWI topology, none otherwise."""
    from fxh_data.progress import bar

    keys = ds.split(split, preset)
    if not keys:
        raise ValueError(f"the {split} split is empty")
    train_keys = ds.split("train", preset)
    offset = mean_offset(ds, train_keys)
    faces, v = ds.faces, ds.manifest["vertices"]
    if regions is None and v == BIWI_VERTICES:
        regions = biwi_region("lve"), biwi_region("fdd")
    if regions is not None and max(int(r.max()) for r in regions) >= v:
        raise DatasetError(f"region vertex index {max(int(r.max()) for r in regions)} is beyond this topology's {v} vertices")
    lips, upper = regions if regions is not None else (None, None)
    names = ("model", "template", "mean_offset")
    acc = {n: {"mve": [], "mve_raw": [], "lve": [], "lve_raw": [], "fdd": [], "fdd_raw": [], "mfve_raw": []}
           for n in names}
    subjects = model.cfg.subjects
    for key in bar(iterable=keys, desc=f"eval {split}", unit="seq", disable=not progress):
        s = ds[key]
        t = s.vertices.shape[0]
        gt = np.asarray(s.vertices, np.float32)
        conds = [subjects.index(s.subject)] if s.subject in subjects else range(len(subjects))
        preds = {"model": [predict_sample(model, s.audio, t, s.template, c, s.emotion) for c in conds],
                 "template": [np.repeat(s.template[None], t, 0)],
                 "mean_offset": [np.repeat((s.template + offset)[None], t, 0)]}
        gt_raw = ds.to_raw(s.subject, gt, s.framestats)
        tmpl_raw = ds.template(s.subject, raw=True)
        for name, cands in preds.items():
            rows = {k: [] for k in acc[name]}
            for p in cands:
                p_raw = ds.to_raw(s.subject, p, s.framestats)
                rows["mve"].append(metrics.vertex_errors(p, gt).mean())
                rows["mve_raw"].append(metrics.vertex_errors(p_raw, gt_raw).mean())
                if lips is not None:
                    rows["lve"].append(metrics.lve_per_frame(p, gt, lips))
                    rows["lve_raw"].append(metrics.lve_per_frame(p_raw, gt_raw, lips))
                    rows["fdd"].append(metrics.fdd(p, gt, s.template, upper))
                    rows["fdd_raw"].append(metrics.fdd(p_raw, gt_raw, tmpl_raw, upper))
                if surface:
                    rows["mfve_raw"].append(metrics.mean_face_vertex_error(p_raw, gt_raw, faces))
            for k, v in rows.items():
                if v:
                    acc[name][k].append((np.mean(v, axis=0), t))
    out = {"split": split, "preset": preset or ds.manifest["default_split"], "sequences": len(keys),
           "frames": int(sum(ds[k].vertices.shape[0] for k in keys)), "fps": ds.manifest["fps"],
           "regions": "biwi" if regions is not None and v == BIWI_VERTICES else "given" if regions is not None else None,
           "results": {}}
    for name in names:
        res = {}
        for k, vals in acc[name].items():
            if not vals:
                continue
            if k.startswith("lve"):  # pooled over all frames of all sequences
                res[k] = float(np.concatenate([np.atleast_1d(v) for v, _ in vals]).mean())
            elif k.startswith("mve"):  # pooled over all vertices of all frames
                res[k] = float(sum(v * t for v, t in vals) / sum(t for _, t in vals))
            else:  # per sequence, then the mean over the real sequence count
                res[k] = float(np.mean([v for v, _ in vals]))
        out["results"][name] = res
    return out
