"""Training on a prepared dataset: Huber loss, Adam, batch 1 with gradient accumulation,
seeded and deterministic on CPU, resumable exactly from the last checkpoint."""

from __future__ import annotations

import csv
import json
import os
import shutil
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from fxh_data.corpora import natural_key
from fxh_data.io.atomic import write_json
from fxh_data.reader import PreparedDataset

from .checkpoint import (CHECKPOINTS, CONFIG, load_optimizer, load_weights, optimizer_tensors, save_weights,
                         write_config)
from .encoder import DEFAULT_ENCODER
from .facexhubert import FaceXHuBERT, ModelConfig, one_hot


@dataclass
class TrainOptions:
    encoder: str = DEFAULT_ENCODER
    epochs: int = 100
    lr: float = 1e-4
    grad_accum: int = 1
    seed: int = 0
    device: str = "auto"
    preset: str | None = None  # split preset; default: the dataset's
    freeze: str = "paper"
    gru_layers: int = 2
    gru_hidden: int = 256
    save_every: int = 1
    resume: bool = False
    progress: bool = True


def pick_device(name: str) -> torch.device:
    if name != "auto":
        return torch.device(name)
    if torch.cuda.is_available():
        return torch.device("cuda")
    if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        return torch.device("mps")
    return torch.device("cpu")


class Batches:
    """Samples of a split as model inputs (batch 1), with each subject's conditioning."""

    def __init__(self, ds: PreparedDataset, keys: list[str], subjects: list[str], device: torch.device) -> None:
        self.ds, self.keys, self.subjects, self.device = ds, keys, subjects, device

    def __len__(self) -> int:
        return len(self.keys)

    def item(self, key: str) -> dict:
        s = self.ds[key]
        t = s.vertices.shape[0]
        return {"key": key, "frames": t, "subject": s.subject, "audio": self._tensor(s.audio),
                "vertices": self._tensor(s.vertices), "template": self._tensor(s.template),
                "emotion": one_hot(s.emotion, 2).to(self.device)}

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        """(1, …) float32 tensor: one copy out of the read-only memory map, straight to the device."""
        out = torch.empty((1, *array.shape), dtype=torch.float32)
        out.numpy()[0] = array
        return out.to(self.device)

    def conditionings(self, subject: str) -> list[torch.Tensor]:
        """The subject's own one-hot; for a subject unseen in training, each training subject's
        (as upstream evaluates unseen subjects)."""
        n = len(self.subjects)
        idx = [self.subjects.index(subject)] if subject in self.subjects else range(n)
        return [one_hot(i, n).to(self.device) for i in idx]


def _checkpoint(model, optimizer, run: str, name: str, state: dict) -> None:
    """Weights, and for 'last' what resuming needs: optimiser state and the RNG state."""
    folder = os.path.join(run, CHECKPOINTS)
    save_weights(os.path.join(folder, f"{name}.safetensors"), model.state_dict(), {"epoch": state["epoch"]})
    if name == "last":
        tensors, rest = optimizer_tensors(optimizer)
        tensors["rng.torch"] = torch.get_rng_state()
        save_weights(os.path.join(folder, f"{name}.optim.safetensors"), tensors)
        state = {**state, "optimizer": rest}
    write_json(os.path.join(folder, f"{name}.json"), state)


def _write_metrics(run: str, rows: list[dict]) -> None:
    with open(os.path.join(run, "metrics.jsonl.partial"), "w") as f:
        for r in rows:
            f.write(json.dumps(r, sort_keys=True) + "\n")
    os.replace(os.path.join(run, "metrics.jsonl.partial"), os.path.join(run, "metrics.jsonl"))
    with open(os.path.join(run, "metrics.csv.partial"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["epoch", "train_loss", "val_loss", "seconds", "lr"])
        w.writeheader()
        w.writerows(rows)
    os.replace(os.path.join(run, "metrics.csv.partial"), os.path.join(run, "metrics.csv"))
    plot_losses(rows, os.path.join(run, "loss.png"))


def plot_losses(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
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
    fig.savefig(path + ".partial.png")
    plt.close(fig)
    os.replace(path + ".partial.png", path)


def evaluate_loss(model, batches: Batches, loss_fn) -> float | None:
    if not len(batches):
        return None
    model.eval()
    total = 0.0
    with torch.no_grad():
        for key in batches.keys:
            b = batches.item(key)
            conds = batches.conditionings(b["subject"])
            feats = model.encode(b["audio"], b["frames"])
            total += sum(loss_fn(model.decode(feats, c, b["emotion"], b["template"])[0], b["vertices"]).item()
                         for c in conds) / len(conds)
    return total / len(batches)


def train(dataset: str, run: str, opts: TrainOptions) -> dict:
    """Train (or resume) into ``run``; returns a summary."""
    from fxh_data.progress import bar as progress_bar

    ds = PreparedDataset(dataset)
    preset = opts.preset or ds.manifest["default_split"]
    train_keys, val_keys = ds.split("train", preset), ds.split("val", preset)
    if not train_keys:
        raise ValueError(f"{dataset}: the {preset} train split is empty")
    subjects = sorted({ds[k].subject for k in train_keys}, key=natural_key)
    device = pick_device(opts.device)
    torch.manual_seed(opts.seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    os.makedirs(os.path.join(run, CHECKPOINTS), exist_ok=True)
    state_path = os.path.join(run, CHECKPOINTS, "last.json")
    resuming = opts.resume and os.path.exists(state_path)
    if resuming:
        with open(os.path.join(run, CONFIG)) as f:
            config = json.load(f)
        model = FaceXHuBERT(ModelConfig(**config["model"]), pretrained=False)
    else:
        model = FaceXHuBERT(ModelConfig(n_vertices=ds.manifest["vertices"], subjects=subjects, encoder=opts.encoder,
                                        freeze=opts.freeze, gru_layers=opts.gru_layers, gru_hidden=opts.gru_hidden,
                                        output_fps=ds.manifest["fps"]))
        config = {"model": model.cfg.to_json(), "train": asdict(opts), "dataset": {
            "path": os.path.abspath(dataset), "preset": preset, "fps": ds.manifest["fps"],
            "sample_rate": ds.manifest["sample_rate"], "synthetic": ds.manifest["synthetic"],
            "normalisation": ds.manifest["normalisation"], "vertices": ds.manifest["vertices"]}}
        write_config(run, config)
        shutil.copyfile(os.path.join(dataset, ds.manifest["templates"]["file"]), os.path.join(run, "templates.npz"))
    model.to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=opts.lr)
    loss_fn = nn.HuberLoss()
    start_epoch, rows, best = 1, [], float("inf")
    if resuming:
        with open(state_path) as f:
            st = json.load(f)
        model.load_state_dict(load_weights(os.path.join(run, CHECKPOINTS, "last.safetensors")))
        opt_tensors = load_weights(os.path.join(run, CHECKPOINTS, "last.optim.safetensors"))
        torch.set_rng_state(opt_tensors.pop("rng.torch"))
        load_optimizer(optimizer, opt_tensors, st["optimizer"])
        start_epoch = st["epoch"] + 1
        best = float("inf") if st["best_val"] is None else st["best_val"]
        with open(os.path.join(run, "metrics.jsonl")) as f:
            rows = [r for r in map(json.loads, f) if r["epoch"] <= st["epoch"]]
    train_b = Batches(ds, train_keys, subjects, device)
    val_b = Batches(ds, val_keys, subjects, device)
    bar = progress_bar(total=(opts.epochs - start_epoch + 1) * len(train_keys), desc="train", unit="seq",
                       disable=not opts.progress)
    for epoch in range(start_epoch, opts.epochs + 1):
        t0 = time.perf_counter()
        model.train()
        order = torch.randperm(len(train_keys), generator=torch.Generator().manual_seed(opts.seed * 100_003 + epoch))
        total = 0.0
        optimizer.zero_grad()
        for i, j in enumerate(order.tolist()):
            b = train_b.item(train_keys[j])
            cond = train_b.conditionings(b["subject"])[0]
            loss = loss_fn(model(b["audio"], b["frames"], cond, b["emotion"], b["template"]), b["vertices"])
            (loss / opts.grad_accum).backward()
            if (i + 1) % opts.grad_accum == 0 or i + 1 == len(order):
                optimizer.step()
                optimizer.zero_grad()
            total += loss.item()
            bar.update()
            bar.set_postfix(epoch=epoch, loss=f"{total / (i + 1):.3g}")
        val = evaluate_loss(model, val_b, loss_fn)
        rows.append({"epoch": epoch, "train_loss": total / len(order), "val_loss": val,
                     "seconds": round(time.perf_counter() - t0, 3), "lr": opts.lr})
        improved = val is not None and val < best
        if improved:
            best = val
        state = {"epoch": epoch, "best_val": None if best == float("inf") else best}
        if improved or (val is None and epoch == opts.epochs):
            _checkpoint(model, optimizer, run, "best", state)
        if epoch % opts.save_every == 0 or epoch == opts.epochs:
            _checkpoint(model, optimizer, run, "last", state)
        _write_metrics(run, rows)
    bar.close()
    return {"run": run, "epochs": opts.epochs, "subjects": subjects, "train": len(train_keys), "val": len(val_keys),
            "device": str(device), "best_val": None if best == float("inf") else best, "metrics": rows}
