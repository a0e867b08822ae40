"""``inspect --plot``: the pictures to look at before training, and the numbers they show.

Four panels of one PNG (matplotlib's Agg renderer, without pyplot, so a notebook's backend is
left alone):

- seconds of scan per subject (frames / fps);
- a histogram of frames per sample;
- a histogram of the audio − scan duration mismatch that prepare measured (the manifest's
  ``mismatch_s``, seconds, positive when the audio is longer), with prepare's tolerance marked;
- per region, the distribution over sequences of each sequence's mean displacement from its
  subject's template: the mean over frames and the region's vertices of ‖vertex − template‖₂,
  in the corpus' raw units (BIWI: mm) — the normalised units of the faceXhubert recipe differ per
  axis and per subject. Regions on the BIWI topology: lips (CodeTalker's LVE list), upper face
  (its FDD list) and the rest; on other topologies all vertices.

``plot_summary`` computes the numbers (from the manifest and the shards); ``write_plot`` draws them
and writes the PNG atomically.
"""

from __future__ import annotations

import io
import os

import numpy as np

from fxh_data.assets import biwi_region
from fxh_data.corpora.biwi import BIWI_VERTICES
from fxh_data.dataset.reader import PreparedDataset, require_vertices
from fxh_data.io.atomic import write_bytes
from fxh_data.io.outdir import check_new_file

FIGURE_INCHES = (12.0, 8.0)
DPI = 100  # so the PNG is 1200 × 800 pixels
HISTOGRAM_BINS = 20
CHUNK_FRAMES = 16  # frames mapped to raw units at once: bounded memory on long sequences


def regions(n_vertices: int) -> dict[str, np.ndarray]:
    """Vertex indices (int64) per region: lips, upper face and the rest on the BIWI topology
    (the bundled lists), all vertices on any other."""
    if n_vertices != BIWI_VERTICES:
        return {"all vertices": np.arange(n_vertices)}
    lips, upper = biwi_region("lve"), biwi_region("fdd")
    return {"lips": lips, "upper face": upper,
            "rest": np.setdiff1d(np.arange(n_vertices), np.concatenate([lips, upper]))}


def displacement(ds: PreparedDataset, key: str, parts: dict[str, np.ndarray], progress=None) -> dict[str, float]:
    """Sample ``key``'s mean over frames and each region's vertices of ‖vertex − template‖₂, raw
    units (float). ``progress``: called with each chunk's frame count."""
    s = ds[key]
    template = ds.template(s.subject, raw=True)
    distance = np.empty(s.vertices.shape[:2], np.float64)  # (T, V)
    for i in range(0, len(s.vertices), CHUNK_FRAMES):
        framestats = None if s.framestats is None else s.framestats[i:i + CHUNK_FRAMES]
        raw = ds.to_raw(s.subject, s.vertices[i:i + CHUNK_FRAMES], framestats)
        distance[i:i + CHUNK_FRAMES] = np.linalg.norm(raw - template, axis=-1)
        if progress:
            progress(len(raw))
    return {name: float(distance[:, idx].mean()) for name, idx in parts.items()}


def _histogram(values: list, whole: bool = False) -> dict:
    """``HISTOGRAM_BINS`` equal bins over the values' range; ``whole``: integers, each bin a
    whole number of them centred on integers (at most ``HISTOGRAM_BINS`` bins)."""
    v = np.asarray(values, np.float64)
    bins = HISTOGRAM_BINS
    if whole:
        span = int(v.max() - v.min()) + 1
        width = -(-span // HISTOGRAM_BINS)
        bins = v.min() - 0.5 + width * np.arange(-(-span // width) + 1)
    counts, edges = np.histogram(v, bins=bins)
    return {"values": values, "edges": edges.tolist(), "counts": counts.tolist()}


def plot_summary(folder: str, progress=None) -> dict:
    """The numbers ``write_plot`` draws, per sample in the manifest's (key) order:
    ``subject_seconds`` (subject → seconds of scan), ``frames`` and ``mismatch_s`` (each
    ``values`` per sample, and the histogram drawn: ``edges``, ``counts``; ``mismatch_s`` also
    ``tolerance_s``), ``displacement`` (``regions``: region → vertex count; ``per_sample``: key →
    region → mean ‖vertex − template‖₂ in raw units). Reads every sample's vertices once;
    ``progress`` is called with frame counts as they are done."""
    ds = PreparedDataset(folder)
    require_vertices(ds, "inspect --plot")
    m = ds.manifest
    fps = m.fps
    samples = m.samples
    parts = regions(m.vertices)
    return {
        "dataset": folder,
        "corpus": m.corpus,
        "synthetic": m.synthetic,
        "fps": fps,
        "keys": [s.key for s in samples],
        "subject_seconds": {subject: sum(s.frames for s in samples if s.subject == subject) / fps
                            for subject in m.subjects},
        "frames": _histogram([s.frames for s in samples], whole=True),
        "mismatch_s": {**_histogram([s.mismatch_s for s in samples]),
                       "tolerance_s": m.alignment["tolerance_s"]},
        "displacement": {"units": "raw", "regions": {name: len(idx) for name, idx in parts.items()},
                         "per_sample": {s.key: displacement(ds, s.key, parts, progress) for s in samples}},
    }


def draw(summary: dict) -> bytes:
    """The PNG of a ``plot_summary`` (``FIGURE_INCHES`` at ``DPI``)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGURE_INCHES, dpi=DPI)
    (by_subject, frames), (mismatch, moved) = fig.subplots(2, 2)
    seconds = summary["subject_seconds"]
    by_subject.bar(list(seconds), list(seconds.values()), color="tab:blue")
    by_subject.set(title="scan duration per subject", ylabel="seconds")
    by_subject.tick_params(axis="x", labelrotation=90 if max(map(len, seconds), default=0) > 3 else 0)

    h = summary["frames"]
    frames.stairs(h["counts"], h["edges"], fill=True, color="tab:blue")
    frames.set(title="frames per sample", xlabel=f"frames (at {summary['fps']} fps)", ylabel="samples")
    for histogram in (frames, mismatch):
        histogram.yaxis.get_major_locator().set_params(integer=True)  # sample counts

    h = summary["mismatch_s"]
    mismatch.stairs(h["counts"], h["edges"], fill=True, color="tab:orange")
    for x in (-h["tolerance_s"], h["tolerance_s"]):
        mismatch.axvline(x, color="k", linestyle="--", linewidth=1)
    mismatch.set(title=f"audio − scan duration (dashed: prepare's tolerance ±{h['tolerance_s']:g} s)",
                 xlabel="seconds (positive: audio longer)", ylabel="samples")

    d = summary["displacement"]
    names = list(d["regions"])
    moved.boxplot([[d["per_sample"][k][name] for k in summary["keys"]] for name in names])
    moved.set_xticks(range(1, len(names) + 1), [f"{name}\n({d['regions'][name]} vertices)" for name in names])
    moved.set(title="mean |vertex − template| per sequence", ylabel="raw units (the corpus' own)")

    label = "SYNTHETIC " if summary["synthetic"] else ""
    fig.suptitle(f"{label}{summary['corpus']} dataset {summary['dataset']}: {len(summary['keys'])} samples")
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=DPI)
    return png.getvalue()


def write_plot(folder: str, out: str, force: bool = False, progress=None) -> dict:
    """Draw the dataset in ``folder`` into the PNG ``out`` (1200 × 800 pixels), written under a
    temporary name and renamed. ``out`` is refused inside the dataset's folder, and when it exists
    unless ``force``. Returns the ``plot_summary`` drawn."""
    check_new_file(out, force, inputs=(folder,), option="--plot")
    summary = plot_summary(folder, progress)
    png = draw(summary)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    write_bytes(out, png)
    return summary


LOSS_INCHES = (6, 3.6)
LOSS_DPI = 110


def plot_losses(rows: list[dict], path: str) -> None:
    """fxh-train's ``loss.png``: the train and (where there is one) val Huber loss per epoch, log
    scale, written atomically. ``rows``: the run's metrics, each with ``epoch``, ``train_loss`` and
    ``val_loss`` (None without a val split)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=LOSS_INCHES, dpi=LOSS_DPI)
    ax = fig.subplots()
    epochs = [r["epoch"] for r in rows]
    ax.plot(epochs, [r["train_loss"] for r in rows], label="train", marker="o", ms=3)
    if any(r["val_loss"] is not None for r in rows):
        ax.plot(epochs, [r["val_loss"] for r in rows], label="val", marker="o", ms=3)
    ax.set_xlabel("epoch")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set_ylabel("Huber loss (normalised units)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    png = io.BytesIO()
    fig.savefig(png, format="png")
    write_bytes(path, png.getvalue())
