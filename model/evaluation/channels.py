"""``fxh-eval`` on a weights or parameters dataset: errors per channel, and vertex metrics after
decoding both the prediction and the ground truth through a rig.

Per channel c, over every frame t of the split's sequences pooled (N frames in all), e = p − g in
the dataset's channel units (weights, or FLAME's coefficients and radians):

- ``mae``: Σ|e_tc| / N, the mean absolute error; ``rms``: √(Σ e_tc² / N), the root mean square;
- a method's ``mae`` and ``rmse``: the same over every channel of every frame (N·C numbers).

Predictions are matched to the dataset's channels by name (``prediction_view``), never by position.
A subject unseen in training is predicted once per training subject's conditioning, and a frame's
error is the mean over those (|e| and e² each averaged), as the vertex metrics average a
sequence's values over them. Baselines: ``template`` (the neutral: every channel 0, a channel
dataset's template) and ``mean_offset`` (each channel's mean over the training frames).

With a rig (``fxh_data.motion.rig``; weights datasets), both are decoded to vertices of the rig's
topology and scored with the vertex metrics the vertex evaluation uses (``metrics``: MVE, and with
the lip and upper-face lists of the rig's topology, LVE and FDD, FDD's template the rig's
neutral), in the rig's units; MVE and LVE pooled over frames, FDD averaged over sequences.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fxh_data.dataset.predictions import read_prediction
from fxh_data.dataset.reader import PreparedDataset, Sample
from fxh_data.errors import DatasetError, InputError, UsageError
from fxh_data.motion.channels import ChannelSet, order_into
from fxh_data.motion.representation import WEIGHTS, Representation
from fxh_model.evaluation import metrics
from fxh_model.inference.files import channels_file, read_channels

CHANNEL_METRICS = ("mae", "rmse")  # a method's, over every channel of every frame
PER_CHANNEL = ("mae", "rms")  # each channel's
VERTEX_METRICS = ("mve", "lve", "fdd")  # after decoding through a rig (rig units)

# A method: a sample → its (T, C) float predictions in the dataset's channel order (several for a
# subject unseen in training)
ChannelMethod = Callable[[Sample], list[np.ndarray]]


def channel_set(motion: Representation) -> ChannelSet:
    """The dataset's channels as the set predictions are matched to by name."""
    return ChannelSet(motion.channel_set or motion.model, tuple(motion.channels))


def prediction_view(file: str, motion: Representation) -> np.ndarray:
    """The (T, C) prediction ``file`` with its columns in the dataset's channel order, matched by
    the names of its sidecar (``files.read_channels``). DatasetError, one line, for a file without
    a sidecar, of another shape than (T, its names), or whose names are not the dataset's channels
    (one missing, unknown or given twice: the sidecar and the channel named)."""
    pred = read_prediction(file)
    names = read_channels(file)
    if names is None:
        raise DatasetError(f"{file}: no channel names beside it: {channels_file(file)} (the JSON fxh-predict writes; "
                           "for another model's file {\"channels\": [the columns' names]}) says which column is which")
    if pred.ndim != 2 or pred.shape[1] != len(names):
        raise DatasetError(f"{file}: shape {pred.shape} is not (T, {len(names)}): {channels_file(file)} names "
                           f"{len(names)} channels")
    try:
        order = order_into(names, channel_set(motion), channels_file(file))
    except InputError as exc:
        raise DatasetError(str(exc)) from None
    return pred[:, order]


def model_channels(model, ds: PreparedDataset, audio_context: str) -> ChannelMethod:
    """A channel model as a method (``evaluate.model_predictor``'s conditioning and audio), its
    output columns put in the dataset's order by name."""
    from fxh_model.evaluation.evaluate import model_emotion, predict_sample
    from fxh_model.modes import FULL

    motion = ds.manifest.motion
    order = order_into(model.cfg.channels, channel_set(motion), "the model's channels")
    subjects, zeros = model.cfg.subjects, np.zeros(motion.width, np.float32)

    def predict(s: Sample) -> list[np.ndarray]:
        audio = s.audio_full if audio_context == FULL else s.audio
        conditions = [subjects.index(s.subject)] if s.subject in subjects else range(len(subjects))
        emotion = model_emotion(model.cfg, ds.emotions[s.emotion], s.intensity, s.key)
        return [predict_sample(model, audio, len(s.motion), zeros, c, emotion, s.intensity)[:, order]
                for c in conditions]
    return predict


def channel_baselines(ds: PreparedDataset, preset: str | None, with_mean: bool) -> dict[str, ChannelMethod]:
    """``template``: every channel 0; with ``with_mean``, ``mean_offset``: each channel's mean over the
    training split's frames (float64 sums, float32 like the motion)."""
    still = {"template": np.zeros(ds.manifest.motion.width, np.float32)}
    if with_mean:
        keys = ds.split("train", preset)
        total = sum(np.asarray(ds[k].motion, np.float64).sum(0) for k in keys)
        still["mean_offset"] = (total / sum(ds.record(k).frames for k in keys)).astype(np.float32)
    return {name: (lambda s, v=v: [np.repeat(v[None], len(s.motion), 0)]) for name, v in still.items()}


class RigDecoding:
    """Vertex metrics through a rig: ``rig`` (``fxh_data.motion.rig.Rig``) in the dataset's channel
    order (``Rig.ordered``), ``regions`` (lip, upper-face) indices into its topology or None."""

    def __init__(self, rig, regions: tuple[np.ndarray, np.ndarray] | None) -> None:
        if regions is not None and max(int(r.max()) for r in regions) >= len(rig.neutral):
            raise DatasetError(f"region vertex index {max(int(r.max()) for r in regions)} is beyond the rig's "
                               f"{len(rig.neutral)} vertices ({rig.source}): --regions must index the rig's topology")
        self.rig, self.regions = rig, regions

    def scores(self, preds: list[np.ndarray], gt: np.ndarray) -> dict[str, float]:
        """One sequence's MVE (and LVE, FDD) of its predictions, each decoded, averaged over them."""
        truth = self.rig.decode(gt)
        values = []
        for pred in preds:
            decoded = self.rig.decode(pred)
            v = {"mve": float(metrics.vertex_errors(decoded, truth).mean())}
            if self.regions is not None:
                lips, upper = self.regions
                v["lve"] = float(metrics.lve_per_frame(decoded, truth, lips).mean())
                v["fdd"] = metrics.fdd(decoded, truth, self.rig.neutral, upper)
            values.append(v)
        return {k: float(np.mean([v[k] for v in values])) for k in values[0]}

    def describe(self) -> dict:
        return {"rig": self.rig.source, "sha256": self.rig.sha256, "vertices": len(self.rig.neutral),
                "regions": None if self.regions is None else {"lve_vertices": len(self.regions[0]),
                                                              "fdd_vertices": len(self.regions[1])}}


def rig_decoding(motion: Representation, rig, regions: tuple[np.ndarray, np.ndarray] | None) -> RigDecoding | None:
    """What a dataset of ``motion`` is scored through: ``rig`` (a ``fxh_data.motion.rig.Rig``, or None)
    put in the dataset's channel order, ``regions`` indices into its topology; None without a rig.
    UsageError for a rig on a vertex or parameters dataset, or --regions on a channel dataset
    without a rig (it has no topology of its own for them to index)."""
    if motion.kind != WEIGHTS and rig is not None:
        raise UsageError(f"--rig decodes blendshape weights; this dataset holds {motion.describe()}")
    if motion.is_vertices or rig is None:
        if regions is not None and not motion.is_vertices:
            raise UsageError("--regions: a weights or parameters dataset has no vertices; the lip and upper-face lists "
                             "index a rig's topology: give --rig too")
        return None
    return RigDecoding(rig.ordered(motion.channels), regions)


def score_channels(ds: PreparedDataset, split: str, preset: str | None, methods: dict[str, ChannelMethod],
                   progress: bool = True, decoding: RigDecoding | None = None) -> dict:
    """Every method's errors on a split (module docstring). Returns ``results`` (method → {"mae",
    "rmse"}, and "mve", "lve", "fdd" with ``decoding``), ``per_channel`` (method → channel name →
    {"mae", "rms"}), ``per_sequence`` rows (key, subject, frames, method, mae, rmse, and the
    vertex metrics), the channels and the representation."""
    from fxh_data.progress import bar
    from fxh_model.evaluation.evaluate import summarise

    motion = ds.manifest.motion
    keys = ds.split(split, preset)
    if not keys:
        raise UsageError(f"the {split} split is empty")
    absolute: dict[str, list[np.ndarray]] = {name: [] for name in methods}  # (T, C) float64 per sequence
    squared: dict[str, list[np.ndarray]] = {name: [] for name in methods}
    rows = []
    for key in bar(iterable=keys, desc=f"eval {split}", unit="seq", disable=not progress):
        s = ds[key]
        gt = np.asarray(s.motion, np.float64)
        for name, predict in methods.items():
            preds = predict(s)
            errors = [np.asarray(p, np.float64) - gt for p in preds]
            a, q = np.mean([np.abs(e) for e in errors], axis=0), np.mean([e * e for e in errors], axis=0)
            absolute[name].append(a)
            squared[name].append(q)
            row = {"key": key, "subject": s.subject, "frames": len(gt), "method": name,
                   "mae": float(a.mean()), "rmse": float(np.sqrt(q.mean()))}
            if decoding is not None:
                row.update(decoding.scores(preds, np.asarray(s.motion, np.float32)))
            rows.append(row)
    results, per_channel = {}, {}
    for name in methods:
        a, q = np.concatenate(absolute[name]), np.concatenate(squared[name])
        results[name] = {"mae": float(a.mean()), "rmse": float(np.sqrt(q.mean()))}
        if decoding is not None:
            results[name].update(summarise([r for r in rows if r["method"] == name]))
        per_channel[name] = {c: {"mae": float(m), "rms": float(r)}
                             for c, m, r in zip(motion.channels, a.mean(0), np.sqrt(q.mean(0)), strict=True)}
    return {"split": split, "preset": preset or ds.manifest.default_split, "sequences": len(keys),
            "frames": sum(r["frames"] for r in rows) // len(methods), "fps": ds.manifest.fps,
            "representation": motion.to_json(), "motion": motion.describe(), "channels": list(motion.channels),
            "decoded": None if decoding is None else decoding.describe(),
            "results": results, "per_channel": per_channel, "per_sequence": rows}
