"""Training on a prepared dataset: Huber loss, Adam, batch 1 with gradient accumulation,
every generator seeded and checkpointed (deterministic on CPU, SpecAugment masking included),
resumable exactly from the last checkpoint. ``alignment`` and ``audio_context`` (fxh's, or the
authors' code's: facexhubert's docstring and ``modes``) are kept in the run's config; with the
upstream alignment the loss covers only the frames the audio reaches, as upstream's does.

Training refuses what it cannot trust: a dataset that fails validate (all of it but the hashing), an
output folder that is neither new, empty nor a run of fxh-train's, a checkpoint whose files
disagree, a dataset unlike the one a resumed run started on. A loss or weight that stops being
finite ends training with one line, the last checkpoint untouched."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import torch
from torch import nn

from fxh_data.dataset.manifest import CHECKSUM_FIELD
from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.remote import local_folder
from fxh_data.dataset.torch_dataset import BucketBatches
from fxh_data.errors import DatasetError, ProcessLost, TrainingDiverged, UsageError
from fxh_data.exports.plots import plot_losses
from fxh_data.faults import crash_point
from fxh_data.io.atomic import write_bytes
from fxh_data.io.outdir import OutputFolder
from fxh_model.checkpoint import (
    BEST,
    CHECKPOINTS,
    LAST,
    OPTIM,
    WEIGHTS,
    CheckpointError,
    check_fits,
    dataset_terms,
    load_checkpoint,
    load_into,
    load_optimizer,
    optimizer_tensors,
    read_pointer,
    read_run_config,
    remove_unreferenced,
    save_checkpoint,
    write_config,
)
from fxh_model.device import pick_device
from fxh_model.evaluation.channels import rig_decoding
from fxh_model.modes import AUDIO_CONTEXTS, BF16, FP16, PRECISIONS
from fxh_model.network.encoder import FREEZE_PRESETS
from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig
from fxh_model.training.data import Batch, ConditionedSamples, collate, split_subjects
from fxh_model.training.distributed import Distributed, lost_peer, peer_words
from fxh_model.training.loss import output_losses, release_buffers
from fxh_model.training.options import TrainOptions, model_options
from fxh_model.training.rng import restore_rng, rng_state, seed_everything

AUTOCAST = {BF16: torch.bfloat16, FP16: torch.float16}  # fp32: no autocast
SCALER = "scaler"  # the checkpoint state's entry for fp16's GradScaler


def adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam, in torch's fused implementation where this torch has one for the parameters' device
    (CPU since torch 2.4, CUDA): one vectorised pass over each weight instead of several, ~4× faster
    a step over the 70,110-wide output layer on two CPU cores, where the step is most of a tiny
    encoder's epoch. The same update up to rounding (a few ulp; upstream's loop uses the unfused
    one). A run resumed from a checkpoint keeps the implementation it was started with."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except RuntimeError:  # no fused kernel for this device in this torch
        return torch.optim.Adam(params, lr=lr)


LOST_WORKER = "DataLoader worker (pid"  # how torch's RuntimeError on a DataLoader worker that died begins


def _checkpoint(model, optimizer, scaler: torch.amp.GradScaler, run: str, state: dict,
                pointers: tuple[str, ...]) -> None:
    """The weights, and what resuming needs: the optimiser state, every generator's state and
    fp16's loss scale (``GradScaler.state_dict()``: five scalars, kept in the JSON state; {} when
    the scaler is off)."""
    tensors, rest = optimizer_tensors(optimizer)
    rng, rng_rest = rng_state()
    save_checkpoint(run, model.state_dict(), {**tensors, **rng},
                    {**state, "optimizer": rest, "rng": rng_rest, SCALER: scaler.state_dict()}, pointers)


METRIC_COLUMNS = ("epoch", "train_loss", "val_loss", "seconds", "lr")  # metrics.csv's; a channel run's adds "val_mae"


def _write_metrics(run: str, rows: list[dict]) -> None:
    """metrics.jsonl (every field of each epoch's row: a channel run's per-channel validation error
    too) and metrics.csv (``METRIC_COLUMNS``, and the validation's mean absolute error of a channel
    run), and the loss plot."""
    jsonl = "".join(json.dumps(r, sort_keys=True) + "\n" for r in rows)
    write_bytes(os.path.join(run, "metrics.jsonl"), jsonl.encode())
    text = io.StringIO(newline="")
    channel = any("val_mae" in r for r in rows)
    w = csv.DictWriter(text, fieldnames=[*METRIC_COLUMNS, *(("val_mae",) if channel else ())], extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    write_bytes(os.path.join(run, "metrics.csv"), text.getvalue().encode())
    plot_losses(rows, os.path.join(run, "loss.png"))


def evaluate_loss(model, data: ConditionedSamples, dist: Distributed,
                  decoding=None) -> tuple[float | None, dict | None]:
    """The mean over ``data``'s samples of each one's loss (averaged over its subject rows); None
    for an empty split. Each process scores its share of the samples (``Distributed.share``:
    every world-th) and the sums are added across processes, so under torchrun the value is the
    single process's up to the order of the additions. Second: for a weights or parameters model,
    the mean absolute error of its motion, {"val_mae": over every channel of every frame,
    "val_channel_mae": channel name → over every frame}, frames pooled over the samples (each
    sample's error averaged over its subject rows), and with ``decoding`` (an
    ``fxh_model.evaluation.channels.RigDecoding`` in the model's channel order) the vertex metrics
    of the motion decoded through its rig: "val_mve", and "val_lve" where it has regions (rig
    units, pooled over frames as fxh-eval pools them); None for a vertex model or an empty split."""
    if not len(data):
        return None, None
    model.eval()
    total = 0.0
    channels = model.cfg.channels
    errors = None if channels is None else torch.zeros(len(channels), dtype=torch.float64)
    mine = dist.share(range(len(data)))
    covered = 0  # the frames scored; with decoding, each vertex metric's sum of sequence value × frames
    vertex = {} if decoding is None else dict.fromkeys(("mve",) if decoding.regions is None else ("mve", "lve"), 0.0)
    with torch.no_grad():
        for i in mine:
            it = data[i]
            audio, frames = it.audio[None].to(dist.device), len(it.vertices)
            emotion, template, vertices = (t[None].to(dist.device) for t in (it.emotion, it.template, it.vertices))
            feats = model.encode(audio, frames)
            n = model.covered_frames(audio.shape[-1], frames)
            rows = it.subject.to(dist.device)
            hidden = [model.decode_hidden(feats, row[None], emotion)[0] for row in rows]
            total += sum(float(output_losses(h, model.fc, template, vertices, [n])) for h in hidden) / len(rows)
            if errors is not None:
                covered += n
                preds = [model.fc(h)[0, :n] + template for h in hidden]
                errors += sum((p - vertices[0, :n]).abs().double().sum(0).cpu() for p in preds) / len(rows)
                if decoding is not None:
                    scores = decoding.scores([p.cpu().numpy() for p in preds], vertices[0, :n].cpu().numpy())
                    for k in vertex:
                        vertex[k] += scores[k] * n
    total, count = dist.sum(total, len(mine))
    if errors is None:
        return total / count, None
    errors, covered = dist.sum_vector(errors, covered)
    pooled = dist.sum_vector(torch.tensor(list(vertex.values()), dtype=torch.float64), 0)[0].tolist()
    per_channel = (errors / covered).tolist()
    return total / count, {"val_mae": float(errors.sum() / (covered * len(channels))),
                           "val_channel_mae": dict(zip(channels, per_channel, strict=True)),
                           **{f"val_{k}": v / covered for k, v in zip(vertex, pooled, strict=True)}}


def open_dataset(dataset: str) -> PreparedDataset:
    """The prepared dataset, once every check of validate but the hashing passes: schema, the
    manifest's checksum, templates and statistics, file sizes, the tar index, array headers, and
    every sample's values (finite, within validate's bounds: a finite vertex 10²⁰ away trains to a
    loss of 10¹⁷) and metadata. The shards are read, not hashed: hashing is ``fxh-data validate``'s.
    The manifest is read and checked against its schema once, by the reader."""
    from fxh_data.dataset.validate import validate

    try:
        ds = PreparedDataset(dataset)
    except DatasetError:
        ds = None  # validate names the fault as it does for every other one
    errors = validate(dataset, checksums=False, values=True, manifest=None if ds is None else ds.manifest).errors
    if errors:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise DatasetError(f"{dataset}: not a usable prepared dataset: {errors[0]}{more}; "
                           f"fxh-data validate {dataset} lists every fault")
    return ds or PreparedDataset(dataset)  # what the reader refused, validate passed: the reader's word


@dataclass
class Progress:
    """Where a run stands: the epoch being trained, the metrics of those done, the best val loss
    so far and the epoch of the last checkpoint (None before the first)."""

    epoch: int = 1
    rows: list[dict] = field(default_factory=list)
    best: float = math.inf
    saved: int | None = None

    def pointers(self, val: float | None, opts: TrainOptions) -> tuple[str, ...]:
        """The checkpoint pointers this epoch moves, best before last (a kill between the two
        leaves last one epoch behind, and resuming from it redoes that epoch and both); notes a
        better val loss."""
        improved = val is not None and val < self.best
        if improved:
            self.best = val
        best = improved or (val is None and self.epoch == opts.epochs)
        last = self.epoch % opts.save_every == 0 or self.epoch == opts.epochs
        return tuple(name for name, moved in ((BEST, best), (LAST, last)) if moved)

    def state(self) -> dict:
        """What a checkpoint records of it."""
        return {"epoch": self.epoch, "best_val": None if self.best == math.inf else self.best, "metrics": self.rows}


def train(dataset: str, run: str, opts: TrainOptions, rig=None,
          regions: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Train (or resume) into ``run``: a new or empty folder, or a run of fxh-train's (continued
    with ``opts.resume``, refused without once it holds a checkpoint). Returns a summary.
    ``rig`` (a ``fxh_data.motion.rig.Rig``; weights datasets): the validation's vertex metrics
    after decoding through it too (``evaluate_loss``), ``regions`` the lip and upper-face indices
    into its topology for LVE; they change no weight and may differ on resume.

    Under torchrun (WORLD_SIZE > 1) every process trains its share of each global batch of
    ``batch_size`` × world samples with DistributedDataParallel and scores its share of the val
    split, and rank 0 alone writes the run. A global batch larger than the train split is refused."""
    from fxh_data.progress import bar as progress_bar

    # setup: the dataset, its split, this process's place in the run, the run folder (rank 0's)
    _check_options(opts)
    dataset = local_folder(dataset, progress=opts.progress)  # a URL: its verified local cache
    ds = open_dataset(dataset)
    preset = opts.preset or ds.manifest.default_split
    decoding = rig_decoding(ds.manifest.motion, rig, regions)
    train_keys, val_keys = ds.split("train", preset), ds.split("val", preset)
    if not train_keys:
        raise UsageError(f"{dataset}: the {preset} train split is empty")
    subjects = split_subjects(ds, train_keys)
    dist = Distributed.start(pick_device(opts.device))
    seed_everything(opts.seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    with contextlib.ExitStack() as held:
        held.callback(dist.stop)
        held.callback(release_buffers)
        _check_batch(opts.batch_size, dist.world, len(train_keys), preset)  # before the run folder is made
        folder = held.enter_context(OutputFolder(run, "run")) if dist.rank == 0 else None
        model, resumed = _open_run(folder, ds, dataset, run, opts, preset, subjects, dist)
        model.to(dist.device)
        params = [p for p in model.parameters() if p.requires_grad]
        optimizer = adam(params, opts.lr)
        # fp16's loss scale carries across epochs, and across a resume (from its checkpoint)
        scaler = torch.amp.GradScaler(dist.device.type, enabled=opts.precision == FP16)

        # resume: weights, optimiser, generators and loss scale where the checkpoint left them
        progress = Progress() if resumed is None else _resume(model, optimizer, scaler, resumed)
        if opts.front_end_cache and "conv" in FREEZE_PRESETS[opts.freeze]:
            model.cache_front_end(max_bytes=int(opts.front_end_cache_gb * 2**30))
        step = Step(model, opts, dist)
        runner = dist.wrap(step)
        train_data = ConditionedSamples(ds, train_keys, subjects, opts.audio_context)
        val_data = ConditionedSamples(ds, val_keys, subjects, opts.audio_context)
        sampler = BucketBatches(train_data.frames(), opts.batch_size, opts.seed, dist.rank, dist.world)
        loader = torch.utils.data.DataLoader(
            train_data, batch_sampler=sampler, collate_fn=collate, num_workers=opts.workers,
            pin_memory=dist.device.type == "cuda", persistent_workers=opts.workers > 0,
            generator=torch.Generator().manual_seed(opts.seed))  # its seed draw leaves the global generator alone
        bar = progress_bar(total=max(0, opts.epochs - progress.epoch + 1) * len(train_keys), desc="train",
                           unit="seq", disable=not opts.progress or dist.rank != 0)

        with _lost_processes(progress, dist.world):
            for epoch in range(progress.epoch, opts.epochs + 1):
                # epoch: a pass over the train split in its seeded order, then the val loss
                progress.epoch, t0 = epoch, time.perf_counter()
                dist.seed_epoch(opts.seed, epoch)
                sampler.set_epoch(epoch)
                train_loss = _train_epoch(step, runner, dist, optimizer, scaler, loader, sampler, opts, progress, bar)
                val, channel_errors = evaluate_loss(model, val_data, dist, decoding)
                _check_finite(val, params, progress)
                progress.rows.append({"epoch": epoch, "train_loss": train_loss, "val_loss": val,
                                      "seconds": round(time.perf_counter() - t0, 3), "lr": opts.lr,
                                      **(channel_errors or {})})

                # save: the metrics, then (every --save-every epochs, and on a better val loss) a checkpoint
                pointers = progress.pointers(val, opts)
                if dist.rank == 0:
                    _write_metrics(run, progress.rows)  # before the checkpoint: they never lack one of its epochs
                    if pointers:
                        _checkpoint(model, optimizer, scaler, run, progress.state(), pointers)
                progress.saved = epoch if LAST in pointers else progress.saved
                if dist.rank == 0 and pointers:
                    crash_point("checkpoint")  # for the tests: a kill or a signal right after a checkpoint
        bar.close()
        utterances, cached = model.front_end_cached()
    return {"run": run, "epochs": opts.epochs, "subjects": subjects, "train": len(train_keys), "val": len(val_keys),
            "device": str(dist.device), "world_size": dist.world, "rank": dist.rank,
            "best_val": progress.state()["best_val"], "metrics": progress.rows,
            "front_end_cache": {"utterances": utterances, "bytes": cached},
            **({} if ds.manifest.motion.is_vertices else {"motion": ds.manifest.motion.describe()})}


def _open_run(folder: OutputFolder | None, ds: PreparedDataset, dataset: str, run: str, opts: TrainOptions,
              preset: str, subjects: list[str], dist: Distributed) -> tuple[FaceXHuBERT, tuple | None]:
    """The model and the checkpoint to resume from (``_start``), agreed on by every process; then
    on rank 0 (which holds ``folder``) a new run begun, or what a killed save of a resumed one left
    removed. A folder made for a run that could not start goes again."""
    try:
        model, config, resumed = dist.agree(lambda: _start(ds, dataset, run, opts, preset, subjects),
                                            lambda r: 0 if r[2] is None else r[2][2]["epoch"], run)
    except BaseException:
        if folder is not None:
            folder.remove_if_created()
        raise
    if folder is not None:
        if resumed is None:
            _begin(folder, run, ds, config)
        else:
            remove_unreferenced(run)
    return model, resumed


def _resume(model: FaceXHuBERT, optimizer, scaler: torch.amp.GradScaler, resumed: tuple) -> Progress:
    """The checkpoint ``resumed`` (weights, tensors, state) loaded into the model, the generators,
    the optimiser (its hyper-parameters checked against the run's options) and fp16's scaler."""
    weights, tensors, st = resumed
    load_into(model, weights, WEIGHTS)
    restore_rng(tensors, st["rng"])
    expected = _hyperparameters(optimizer)
    load_optimizer(optimizer, tensors, st["optimizer"])
    _check_hyperparameters(_hyperparameters(optimizer), expected)
    if st.get(SCALER):  # a checkpoint of fp32, bf16, or of a version before it was kept: none
        scaler.load_state_dict(st[SCALER])
    best = math.inf if st["best_val"] is None else st["best_val"]
    return Progress(st["epoch"] + 1, st["metrics"], best, st["epoch"])


def _check_finite(val: float | None, params: list[nn.Parameter], progress: Progress) -> None:
    """TrainingDiverged (one line) for a val loss or a weight that is no longer finite."""
    if val is not None and not math.isfinite(val):
        raise TrainingDiverged(_diverged(f"the validation loss is {val}", progress))
    if not all(bool(torch.isfinite(p).all()) for p in params):  # the last step of the epoch overflowed
        raise TrainingDiverged(_diverged("a weight is no longer finite", progress))


@contextlib.contextmanager
def _lost_processes(progress: Progress, world: int):
    """Inside: torch's RuntimeError on a DataLoader worker that died (its SIGCHLD handler's, at any
    point), or a collective whose torchrun peer died, becomes ProcessLost (one line)."""
    try:
        yield
    except RuntimeError as exc:
        if str(exc).startswith(LOST_WORKER):
            raise ProcessLost(f"epoch {progress.epoch}: {str(exc).strip()} (killed, or out of memory): "
                              f"{_kept(progress.saved)}; rerun with --resume") from None
        if lost_peer(exc, world):  # the transport's first line says how
            raise ProcessLost(f"epoch {progress.epoch}: another process of this torchrun run was lost "
                              f"({peer_words(exc)}): {_kept(progress.saved)}; rerun the "
                              "same torchrun command with --resume") from None
        raise


def _check_options(opts: TrainOptions) -> None:
    """Options a caller of ``train`` can get wrong, each refused in one line."""
    if opts.audio_context not in AUDIO_CONTEXTS:
        raise UsageError(f"unknown audio context {opts.audio_context!r}; choose one of {', '.join(AUDIO_CONTEXTS)}")
    if opts.precision not in PRECISIONS:
        raise UsageError(f"unknown precision {opts.precision!r}; choose one of {', '.join(PRECISIONS)}")
    for name in ("batch_size", "grad_accum"):
        if getattr(opts, name) < 1:
            raise UsageError(f"{name} must be at least 1, not {getattr(opts, name)}")
    if not 0 <= opts.front_end_cache_gb < math.inf:
        raise UsageError(f"front_end_cache_gb must be a finite number of GiB, 0 or more, not {opts.front_end_cache_gb}")
    if opts.workers < 0:
        raise UsageError(f"workers must be 0 or more, not {opts.workers}")


def _check_batch(batch_size: int, world: int, samples: int, preset: str) -> None:
    """Refuse, in one line, a global batch (``batch_size`` × ``world`` processes) larger than the
    train split's ``samples``: the one batch of each epoch would hold every sample, and the
    batch size asked for would not be the one trained with."""
    if batch_size * world <= samples:
        return
    processes = f"{world} process" + ("es" if world > 1 else "")
    fits = f"use --batch-size {samples // world} or less" if samples >= world else \
        f"use at most {samples} processes"
    raise UsageError(f"--batch-size {batch_size} with {processes} is more than the {samples} sequences of the "
                     f"{preset} train split: every step would see all {samples}; {fits}")


class Step(nn.Module):
    """One batch's forward pass and per-sample losses, as the module DistributedDataParallel wraps
    (its forward is what DDP synchronises the backward of)."""

    def __init__(self, model: FaceXHuBERT, opts: TrainOptions, dist: Distributed) -> None:
        super().__init__()
        self.model = model
        self.device = dist.device
        self.autocast = AUTOCAST.get(opts.precision)
        if self.autocast is not None and not _autocasts(self.device, self.autocast):
            raise UsageError(f"--precision {opts.precision}: this torch has no {opts.precision} autocast on "
                             f"{self.device.type}; use --precision fp32 or another device")
        self.decode_hidden = torch.compile(model.decode_hidden) if opts.compile else model.decode_hidden

    def forward(self, batch: Batch) -> torch.Tensor:
        """(B,) float32: each sample's loss, the mean over the frames its audio reaches (all of them
        with the fxh alignment; upstream's min(T, pairs), the scan cropped as upstream does:
        ``FaceXHuBERT.covered_frames``)."""
        m = self.model
        frames = batch.frames.tolist()
        with torch.autocast(self.device.type, dtype=self.autocast or torch.float32, enabled=self.autocast is not None):
            feats = m.encode_batch(batch.audios(), frames, batch.keys)
            lengths = batch.frames if len(set(frames)) > 1 else None
            hidden = self.decode_hidden(feats, batch.subject, batch.emotion, lengths=lengths)[0]
            covered_n = [m.covered_frames(n, t) for n, t in zip(batch.samples.tolist(), frames, strict=True)]
            return output_losses(hidden, m.fc, batch.template, batch.vertices, covered_n)


def _autocasts(device: torch.device, dtype: torch.dtype) -> bool:
    """Whether autocast to ``dtype`` works on the device's type (where it does not, torch only warns
    and computes in float32)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with torch.autocast(device.type, dtype=dtype):
            return torch.is_autocast_enabled(device.type) and torch.get_autocast_dtype(device.type) == dtype


def _train_epoch(step: Step, runner: nn.Module, dist: Distributed, optimizer, scaler, loader, sampler: BucketBatches,
                 opts: TrainOptions, progress: Progress, bar) -> float:
    """One pass over the train split in the epoch's seeded order (``BucketBatches``); returns the
    mean loss over its samples. A batch's loss is the mean of its samples' (so its gradient is the
    mean of theirs); ``grad_accum`` batches make one optimiser step. ``runner``: ``step``, or it
    wrapped in DistributedDataParallel; ``scaler``: fp16's gradient scaler (a no-op otherwise).
    ``progress``: the epoch, and that of the last checkpoint, for the message should the loss stop
    being finite."""
    step.model.train()
    weights = sampler.weights()
    total, count = 0.0, 0
    optimizer.zero_grad()
    for i, (batch, weight) in enumerate(zip(loader, weights, strict=True)):
        batch = batch.to(step.device)
        stepping = (i + 1) % opts.grad_accum == 0 or i + 1 == len(weights)
        with dist.no_sync(runner, not stepping):
            losses = runner(batch)
            values = losses.detach()
            bad = [(k, v) for k, v in zip(batch.keys, values.tolist(), strict=True) if not math.isfinite(v)]
            if not dist.all_true(not bad):  # stop before the step: nothing of this epoch reaches a checkpoint
                what = f"the training loss on {bad[0][0]} is {bad[0][1]}" if bad else \
                    "the training loss of another process's sample is not finite"
                raise TrainingDiverged(_diverged(what, progress))
            loss = losses.mean() if weight == 1 else losses.mean() * weight
            scaler.scale(loss / opts.grad_accum).backward()
        if stepping:
            scaler.step(optimizer)
            scaler.update()
            optimizer.zero_grad()
        if weight:
            total += float(values.sum())
            count += len(batch.keys)
        bar.update(len(batch.keys) * dist.world)
        # drawn at the bar's pace (10 s in logs)
        bar.set_postfix(epoch=progress.epoch, loss=f"{total / max(count, 1):.3g}", refresh=False)
    total, count = dist.sum(total, count)
    return total / count


def _start(ds: PreparedDataset, dataset: str, run: str, opts: TrainOptions, preset: str,
           subjects: list[str]) -> tuple[FaceXHuBERT, dict, tuple | None]:
    """The model, the run's config and the checkpoint to resume from ((weights, optimiser tensors,
    state), None to start afresh), every check done. Writes nothing."""
    last = read_pointer(run, LAST)
    if last is not None and not opts.resume:
        raise UsageError(f"{run} already holds a run (checkpoint of epoch {last['epoch']}); "
                         "use --resume to continue it or another -o")
    if last is not None and last["epoch"] > opts.epochs:
        raise UsageError(f"{run} has trained {last['epoch']} epochs already: --epochs {opts.epochs} asks for fewer; "
                         f"--epochs {last['epoch'] + 1} or more continues it")
    if last is None:
        motion = ds.manifest.motion
        channel = None if motion.is_vertices else {"motion": motion.to_json()}  # a vertex run's config as before
        model = FaceXHuBERT(ModelConfig(**model_options(opts), n_vertices=ds.manifest.vertices, subjects=subjects,
                                        output_fps=ds.manifest.fps, emotions=ds.emotions,
                                        intensities=ds.intensities, **(channel or {})))
        config = {"model": model.cfg.to_json(), "train": asdict(opts), "dataset": {
            "path": os.path.abspath(dataset), "preset": preset, "fps": ds.manifest.fps,
            "sample_rate": ds.manifest.sample_rate, "synthetic": ds.manifest.synthetic,
            "normalisation": ds.manifest.normalisation.to_json(), "vertices": ds.manifest.vertices,
            **({} if channel is None else {"representation": channel["motion"]}),
            CHECKSUM_FIELD: ds.manifest.manifest_sha256}}
        return model, config, None
    config = read_run_config(run)
    check_fits(dataset_terms(config["dataset"]), ds.manifest, run, dataset)
    sealed = config["dataset"].get(CHECKSUM_FIELD)  # a run of an earlier version recorded none
    if sealed is not None and sealed != ds.manifest.manifest_sha256:
        raise CheckpointError(f"{run} was trained on {config['dataset']['path']} ({CHECKSUM_FIELD} {sealed}), "
                              f"{dataset} is another dataset ({CHECKSUM_FIELD} {ds.manifest.manifest_sha256}): "
                              "resume with the dataset it started on")
    if (config["dataset"]["preset"], config["model"]["subjects"]) != (preset, subjects):
        raise CheckpointError(f"{run} was trained on the {config['dataset']['preset']} split with subjects "
                              f"{', '.join(config['model']['subjects'])}; {dataset}'s {preset} split has "
                              f"{', '.join(subjects)}: resume with the same dataset and --preset")
    trained_on = ModelConfig(**config["model"])
    if (trained_on.emotions, trained_on.intensities) != (ds.emotions, ds.intensities):
        raise CheckpointError(f"{run} was trained with emotions {', '.join(trained_on.emotions)} and intensities "
                              f"{trained_on.intensities}; {dataset} has {', '.join(ds.emotions)} and {ds.intensities}: "
                              "resume with the same dataset")
    _check_same_training(run, config["train"], opts)
    checkpoint = load_checkpoint(run, LAST)
    return FaceXHuBERT(ModelConfig(**config["model"]), pretrained=False), config, checkpoint


# What a resumed run may change (how far it trains, how it reads, where it runs); every other
# option must stay what the run was started with for its weights to be those of an uninterrupted
# run (the model's own architecture comes from its config). The preset is checked with the dataset.
# Options a run config of an earlier version lacks are taken at their defaults.
_CHANGE_ON_RESUME = ("epochs", "device", "preset", "save_every", "resume", "progress", "workers", "compile",
                     "front_end_cache_gb")
_KEPT_ON_RESUME = tuple(f.name for f in fields(TrainOptions) if f.name not in _CHANGE_ON_RESUME)


def _check_same_training(run: str, trained: dict, opts: TrainOptions) -> None:
    """Refuse, in one line naming each, options that differ from those ``run`` was started with."""
    defaults = TrainOptions()
    differ = [f"--{name.replace('_', '-')} {trained.get(name, getattr(defaults, name))} (not "
              f"{getattr(opts, name)})" for name in _KEPT_ON_RESUME
              if trained.get(name, getattr(defaults, name)) != getattr(opts, name)]
    if differ:
        raise CheckpointError(f"{run} was started with {', '.join(differ)}: resume with the same options "
                              "(only --epochs, --workers, --device, --save-every, --compile may change)")


# What of an Adam parameter group steers its update (the implementation, fused or not, is kept from the checkpoint)
_HYPERPARAMETERS = ("lr", "betas", "eps", "weight_decay", "amsgrad", "maximize")


def _hyperparameters(optimizer: torch.optim.Optimizer) -> list[dict]:
    """Each parameter group's ``_HYPERPARAMETERS`` (sequences as lists: a checkpoint's are JSON)."""
    return [{k: list(g[k]) if isinstance(g.get(k), tuple) else g.get(k) for k in _HYPERPARAMETERS}
            for g in optimizer.param_groups]


def _check_hyperparameters(restored: list[dict], expected: list[dict]) -> None:
    """Refuse a checkpoint whose optimiser hyper-parameters (``_hyperparameters``) are not those of
    the run's options (``expected``): resuming would train with them instead."""
    for got, want in zip(restored, expected, strict=True):
        for k in _HYPERPARAMETERS:
            if got[k] != want[k]:
                raise CheckpointError(f"{OPTIM}: inconsistent checkpoint: its optimiser's {k} is {got[k]}, the run's "
                                      f"options give {want[k]}; refusing to use it")


def _begin(folder: OutputFolder, run: str, ds: PreparedDataset, config: dict) -> None:
    """A run from scratch: the marker first (the folder is fxh-train's from then on), no checkpoint
    of an earlier start, the config and the dataset's templates."""
    folder.write_marker(None)
    if os.path.isdir(os.path.join(run, CHECKPOINTS)):
        shutil.rmtree(os.path.join(run, CHECKPOINTS))
    write_config(run, config)
    with open(os.path.join(ds.folder, ds.manifest.templates.file), "rb") as f:
        write_bytes(os.path.join(run, "templates.npz"), f.read())


def _kept(saved: int | None) -> str:
    return "no checkpoint was written" if saved is None else f"the checkpoint of epoch {saved} is kept"


def _diverged(what: str, progress: Progress) -> str:
    return f"epoch {progress.epoch}: {what}: training diverged (a lower --lr may help); {_kept(progress.saved)}"
