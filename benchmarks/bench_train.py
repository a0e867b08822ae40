"""Benchmark: training epoch time against the upstream training loop, throughput and peak memory
by batch size, and prediction speed.

(1) Seconds per training epoch (paper freeze, CPU) on a synthetic corpus, per encoder (the tiny
    one, and hubert-base's architecture with random weights: no download here), the loops'
    epochs interleaved in one process (so that the shared machine's drift hits all alike):
    - upstream: a faithful recreation of the authors' loop, the same model, each item's vertices
      read with ``np.load`` from a float64 ``.npy`` of shape (T, 3V) (FaceXHuBERT's
      ``vertices_npy/``), batch 1, the conv front end run every step;
    - fxh batch 1 (the paper's configuration: ``fxh_model.training.trainer.train`` itself), without and with
      the front-end cache;
    - fxh batched (4 and 16) with the cache, in each precision of ``--precisions`` (bf16: autocast,
      which on a CPU with AMX runs the matrix products on its tile units).
    An epoch's time is the fastest of epochs 2…E (epoch 1 warms up and fills the cache).
(2) Throughput in seconds of audio trained per second, and peak memory (the maximum resident set
    of a fresh process training 2 epochs with ``train``), per batch size; achieved FLOP/s
    (torch's FLOP counter on one step of each sequence: the matrix products, not Adam's
    elementwise update) against a float32 matrix product on the same cores.
(3) Prediction speed of the hubert-base architecture on the CPU, as seconds of compute per second
    of audio, on the real speech recording.

``--plot PATH`` draws each loop's training loss by epoch and by optimiser step.

    python benchmarks/bench_train.py [--encoders tiny,hubert-base] [--subjects 2] [--sentences 1-8]
                                     [--seconds 2] [--epochs 3] [--batches 1,4,16] [--precisions fp32,bf16]
                                     [--plot loss.png]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

BASE = "hubert-base"  # hubert-base-ls960's architecture, random weights saved as a local encoder folder


def peak_mib() -> float:
    """This process' peak resident set: VmHWM, which starts afresh at exec (Linux keeps
    getrusage's ru_maxrss across exec, so a child would report its parent's peak)."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")) / 1024


def child_fxh(job: dict) -> dict:
    """fxh's trainer itself (for its peak memory): per-epoch seconds and losses from its metrics."""
    from fxh_model.training.trainer import TrainOptions, train

    work = tempfile.mkdtemp(prefix="fxh-bench-run-")
    try:
        r = train(job["dataset"], f"{work}/run", TrainOptions(encoder=job["encoder"], epochs=job["epochs"], lr=1e-4,
                                                              batch_size=job["batch"], front_end_cache=job["cache"],
                                                              precision=job["precision"], progress=False))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"seconds": [m["seconds"] for m in r["metrics"]], "loss": [m["train_loss"] for m in r["metrics"]]}


def fxh_epochs(folder: str, encoder: str, batch: int, cache: bool, precision: str = "fp32"):
    """fxh's training epoch (``fxh_model.training.trainer``'s step, sampler and loader) as a function:
    returns (seconds, mean loss) of the next epoch."""
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.dataset.torch_dataset import BucketBatches
    from fxh_data.progress import bar
    from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig
    from fxh_model.training.data import ConditionedSamples, collate, split_subjects
    from fxh_model.training.distributed import Distributed
    from fxh_model.training.trainer import Progress, Step, TrainOptions, _train_epoch, adam

    ds = PreparedDataset(folder)
    subjects = split_subjects(ds, ds.split("train"))
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(ds.manifest.vertices, subjects, encoder=encoder, emotions=ds.emotions,
                                    intensities=ds.intensities))
    if cache:
        model.cache_front_end()
    opts = TrainOptions(encoder=encoder, batch_size=batch, precision=precision, progress=False)
    dist = Distributed(0, 1, torch.device("cpu"))
    step = Step(model, opts, dist)
    data = ConditionedSamples(ds, ds.split("train"), subjects)
    sampler = BucketBatches(data.frames(), batch, 0)
    loader = torch.utils.data.DataLoader(data, batch_sampler=sampler, collate_fn=collate,
                                         generator=torch.Generator().manual_seed(0))
    optimizer = adam([p for p in model.parameters() if p.requires_grad], opts.lr)  # fxh-train's (fused)
    epoch = 0

    def run() -> tuple[float, float]:
        nonlocal epoch
        epoch += 1
        sampler.set_epoch(epoch)
        t = time.perf_counter()
        loss = _train_epoch(step, step, dist, optimizer, torch.amp.GradScaler("cpu", enabled=False), loader, sampler,
                            opts, Progress(epoch), bar(total=0, disable=True))
        return time.perf_counter() - t, loss

    return run


def upstream_epochs(folder: str, upstream: str, encoder: str):
    """The upstream loop, per item: np.load of the float64 .npy, reshape, FloatTensor; audio held
    in memory as upstream. Returns (seconds, mean loss) of the next epoch."""
    from fxh_data.corpora import natural_key
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig, one_hot

    ds = PreparedDataset(folder)
    keys = ds.split("train")
    subjects = sorted({ds[k].subject for k in keys}, key=natural_key)
    meta = {k: {"audio": np.array(ds[k].audio), "template": np.array(ds[k].template), "subject": ds[k].subject,
                "emotion": ds[k].emotion} for k in keys}
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(ds.manifest.vertices, subjects, encoder=encoder)).train()
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    loss_fn = nn.HuberLoss()

    def run() -> tuple[float, float]:
        t, total = time.perf_counter(), 0.0
        for k in keys:
            m = meta[k]
            vertice = np.load(os.path.join(upstream, k + ".npy"), allow_pickle=False)
            vertice = torch.FloatTensor(vertice).reshape(1, vertice.shape[0], -1, 3)
            audio = torch.FloatTensor(m["audio"])[None]
            template = torch.FloatTensor(m["template"])[None]
            cond = one_hot(subjects.index(m["subject"]), len(subjects))
            loss = loss_fn(model(audio, vertice.shape[1], cond, one_hot(m["emotion"], 2), template), vertice)
            loss.backward()
            opt.step()
            opt.zero_grad()
            total += loss.item()
        return time.perf_counter() - t, total / len(keys)

    return run


def child_flops(job: dict) -> dict:
    """FLOPs of one training step (forward and backward) of every training sequence at batch 1,
    and the cores' float32 matrix-product rate."""
    from torch.utils.flop_counter import FlopCounterMode

    from fxh_data.corpora import natural_key
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig, one_hot

    ds = PreparedDataset(job["dataset"])
    keys = ds.split("train")
    subjects = sorted({ds[k].subject for k in keys}, key=natural_key)
    model = FaceXHuBERT(ModelConfig(ds.manifest.vertices, subjects, encoder=job["encoder"])).train()
    total = 0
    for k in keys:
        s = ds[k]
        with FlopCounterMode(display=False) as fc:
            out = model(torch.from_numpy(np.array(s.audio))[None], len(s.vertices), one_hot(0, len(subjects)),
                        one_hot(0, 2), torch.from_numpy(np.array(s.template))[None])
            nn.functional.huber_loss(out, torch.from_numpy(np.array(s.vertices))[None]).backward()
        total += fc.get_total_flops()
        model.zero_grad()
    a = torch.randn(2048, 2048)
    a @ a
    t = time.perf_counter()
    for _ in range(5):
        a @ a
    return {"flops": total, "matmul_flops_per_s": 5 * 2 * 2048**3 / (time.perf_counter() - t)}


def precision_list(text: str) -> list[str]:
    from fxh_model.modes import PRECISIONS

    chosen = text.split(",")
    if not chosen or any(p not in PRECISIONS for p in chosen):
        raise argparse.ArgumentTypeError(f"{text!r}: choose from {', '.join(PRECISIONS)}, comma-separated")
    return chosen


def loop_label(batch: int, precision: str) -> str:
    return f"fxh batch {batch}, cache" + ("" if precision == "fp32" else f", {precision}")


def plot_curves(curves: dict[str, dict[str, list[float]]], sequences: int, path: str) -> None:
    """Each encoder's training loss per loop, by epoch and by optimiser step (a batch of B makes
    ceil(sequences / B) steps an epoch: at the same learning rate it learns less per epoch)."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(curves), 2, figsize=(12, 4 * len(curves)), dpi=110, squeeze=False)
    for (by_epoch, by_step), (encoder, losses) in zip(axes, curves.items(), strict=True):
        for loop, values in losses.items():
            batch = int(loop.split()[2].rstrip(",")) if loop.startswith("fxh batch") else 1
            steps = math.ceil(sequences / batch)
            style = {"marker": "o", "ms": 3, "label": loop, "linestyle": "--" if loop == "upstream loop" else "-"}
            by_epoch.plot(range(1, len(values) + 1), values, **style)
            by_step.plot([steps * (e + 1) for e in range(len(values))], values, **style)
        for ax, x in ((by_epoch, "epoch"), (by_step, "optimiser steps")):
            ax.set_title(f"encoder {encoder}, synthetic corpus: by {x.split()[-1].rstrip('s')}")
            ax.set_xlabel(x)
            ax.xaxis.get_major_locator().set_params(integer=True)
            ax.set_ylabel("training Huber loss (normalised units)")
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_child(job: dict) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", json.dumps(job)], capture_output=True, text=True,
                         check=False)
    if out.returncode:
        raise RuntimeError(f"{job['kind']} failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--encoders", default=f"tiny,{BASE}", help="encoders compared (tiny, hubert-base)")
    ap.add_argument("--subjects", default="2", help="synthetic subjects (fxh-data synth --subjects)")
    ap.add_argument("--sentences", default="1-8", help="synthetic sentences (fxh-data synth --sentences)")
    ap.add_argument("--seconds", type=float, default=2.0, help="seconds per synthetic sentence")
    ap.add_argument("--epochs", type=int, default=3, help="epochs per loop (the first is a warm-up)")
    ap.add_argument("--batches", default="1,4,16", help="fxh batch sizes timed (with the front-end cache)")
    ap.add_argument("--precisions", type=precision_list, default=["fp32"],
                    help="fxh-train --precision of the batched loops (fp32, bf16, fp16; comma-separated)")
    ap.add_argument("--plot", help="write the loops' training loss by epoch and by step to this PNG")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        job = json.loads(args.child)
        result = {"fxh": child_fxh, "flops": child_flops}[job["kind"]](job)
        print(json.dumps({**result, "peak_mib": peak_mib()}))
        return
    work = tempfile.mkdtemp(prefix="fxh-bench-train-")
    try:
        measure(args, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def measure(args: argparse.Namespace, work: str) -> None:
    """Everything ``main`` prints, made and measured in the folder ``work``."""
    from transformers import HubertModel

    from fxh_data.assets import SPEECH_WAV
    from fxh_data.corpora import natural_key
    from fxh_data.dataset.reader import PreparedDataset
    from fxh_model.inference.predict import predict_file
    from fxh_model.network.encoder import base_config
    from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig

    exe = [sys.executable, "-m", "fxh_cli.data"]
    subprocess.run(exe + ["synth", f"{work}/c", "--subjects", args.subjects, "--sentences", args.sentences,
                          "--seconds", str(args.seconds), "--quiet", "--no-gaps"],
                   check=True, stdout=subprocess.DEVNULL)
    subprocess.run(exe + ["prepare", *sorted(glob.glob(f"{work}/c/*.tgz")), "-o", f"{work}/d", "--quiet"], check=True,
                   stdout=subprocess.DEVNULL)
    ds = PreparedDataset(f"{work}/d")
    keys = ds.split("train")
    subjects = sorted({ds[k].subject for k in keys}, key=natural_key)
    os.makedirs(f"{work}/up")  # the upstream layout: float64 (T, 3V) .npy per sequence
    for k in keys:
        s = ds[k]
        np.save(f"{work}/up/{k}.npy", np.asarray(s.vertices, np.float64).reshape(len(s.vertices), -1))
    torch.manual_seed(0)
    HubertModel(base_config()).save_pretrained(f"{work}/{BASE}")
    frames = sum(ds[k].vertices.shape[0] for k in keys)
    audio_s = sum(len(ds[k].audio) for k in keys) / 16_000
    print(f"machine: {machine()}; torch {torch.__version__}, {torch.get_num_threads()} threads; "
          f"load average before: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    print(f"corpus: SYNTHETIC, {len(keys)} training sequences, {frames} frames, {audio_s:.1f} s of audio "
          f"(~{args.seconds} s each), {ds.manifest.vertices} vertices; paper freeze; {args.epochs} epochs per "
          "loop, epochs interleaved in one process, the fastest after the first kept")
    batches = [int(b) for b in args.batches.split(",")]
    precisions = args.precisions
    curves = {}
    for name in args.encoders.split(","):
        encoder = f"{work}/{BASE}" if name == BASE else name
        loops = {"upstream loop": upstream_epochs(f"{work}/d", f"{work}/up", encoder),
                 "fxh batch 1, no cache": fxh_epochs(f"{work}/d", encoder, 1, False),
                 **{loop_label(b, p): fxh_epochs(f"{work}/d", encoder, b, True, p)
                    for p in precisions for b in batches}}
        times = {loop: [] for loop in loops}
        losses = {loop: [] for loop in loops}
        for _ in range(args.epochs):  # interleaved: drift in the machine's speed hits every loop alike
            for loop, run in loops.items():
                secs, loss = run()
                times[loop].append(secs)
                losses[loop].append(loss)
        del loops
        base = {"dataset": f"{work}/d", "encoder": encoder, "epochs": 2, "cache": True}
        peak = {loop_label(b, p): run_child({**base, "kind": "fxh", "batch": b, "precision": p})["peak_mib"]
                for p in precisions for b in batches}
        flops = run_child({**base, "kind": "flops"})
        up = min(times["upstream loop"][1:])
        print(f"\nencoder {name}: {flops['flops'] / 1e9:.1f} GFLOP per epoch (matrix products, forward + backward); "
              f"the cores' float32 matrix product: {flops['matmul_flops_per_s'] / 1e9:.1f} GFLOP/s")
        print(f"{'loop':30} {'s/epoch':>8} {'epoch 1':>8} {'vs upstream':>11} {'audio s/s':>9} {'GFLOP/s':>8} "
              f"{'peak MiB':>9}  loss by epoch")
        for loop, t in times.items():
            best = min(t[1:])
            mem = f"{peak[loop]:9.0f}" if loop in peak else f"{'':9}"
            print(f"{loop:30} {best:8.2f} {t[0]:8.2f} {up / best:10.2f}x {audio_s / best:9.2f} "
                  f"{flops['flops'] / best / 1e9:8.1f} {mem}  " + " ".join(f"{x:.4g}" for x in losses[loop]))
        curves[name] = losses
    torch.manual_seed(0)
    model = FaceXHuBERT(ModelConfig(ds.manifest.vertices, subjects), pretrained=False).eval()  # hubert-base config
    template = ds.template(subjects[0])
    t = time.perf_counter()
    r = predict_file(model, SPEECH_WAV, f"{work}/pred.npy", template, ds.stats(subjects[0]), 0, 0)
    secs = time.perf_counter() - t
    print(f"\nprediction, hubert-base architecture on CPU: {secs:.2f} s for {r['seconds']:.2f} s of audio = "
          f"{secs / r['seconds']:.3f} s per second of audio ({r['seconds'] / secs:.1f}x real time)")
    print(f"load average after: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if args.plot:
        plot_curves(curves, len(keys), args.plot)
        print(f"loss curves: {args.plot}")


if __name__ == "__main__":
    main()
