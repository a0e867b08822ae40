"""Benchmark: training epoch time against the upstream training loop, and prediction speed.

(1) Seconds per training epoch on a synthetic corpus, fxh's loop (memory-mapped float32 shards)
    against a faithful recreation of the upstream loop on the same machine in the same run: the
    same model, but each item's vertices read with ``np.load`` from a float64 ``.npy`` of shape
    (T, 3V) (FaceXHuBERT's ``vertices_npy/``), converted to a float32 tensor, batch 1.
(2) Prediction speed of the hubert-base architecture (random weights: no download here) on the
    CPU, as seconds of compute per second of audio, on the real speech recording.

    python benchmarks/bench_train.py [--encoder tiny] [--subjects 4] [--sentences 1-8] [--seconds 4]
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
from torch import nn

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402


def epoch_fxh(model, ds, keys, subjects, opt, loss_fn) -> float:
    from fxh_model.train import Batches

    b = Batches(ds, keys, subjects, torch.device("cpu"))
    t = time.perf_counter()
    for k in keys:
        item = b.item(k)
        loss = loss_fn(model(item["audio"], item["frames"], b.conditionings(item["subject"])[0], item["emotion"],
                             item["template"]), item["vertices"])
        loss.backward()
        opt.step()
        opt.zero_grad()
    return time.perf_counter() - t


def epoch_upstream(model, folder, keys, meta, subjects, opt, loss_fn) -> float:
    """Per item: np.load of the float64 .npy, reshape, FloatTensor; audio held in memory as upstream."""
    from fxh_model.facexhubert import one_hot

    t = time.perf_counter()
    for k in keys:
        m = meta[k]
        vertice = np.load(os.path.join(folder, "vertices_npy", k + ".npy"), allow_pickle=True)
        vertice = torch.FloatTensor(vertice).reshape(1, vertice.shape[0], -1, 3)
        audio = torch.FloatTensor(m["audio"])[None]
        template = torch.FloatTensor(m["template"])[None]
        cond = one_hot(subjects.index(m["subject"]), len(subjects))
        loss = loss_fn(model(audio, vertice.shape[1], cond, one_hot(m["emotion"], 2), template), vertice)
        loss.backward()
        opt.step()
        opt.zero_grad()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--encoder", default="tiny", help="encoder for the epoch comparison (tiny: CPU-sized)")
    ap.add_argument("--subjects", default="4")
    ap.add_argument("--sentences", default="1-8")
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--epochs", type=int, default=2, help="epochs timed per loop (after one warm-up epoch)")
    ap.add_argument("--predict-seconds", type=float, default=11.5)
    args = ap.parse_args()
    torch.manual_seed(0)
    from fxh_data.assets import SPEECH_WAV
    from fxh_data.corpora import natural_key
    from fxh_data.reader import PreparedDataset
    from fxh_model.facexhubert import FaceXHuBERT, ModelConfig
    from fxh_model.predict import predict_file

    work = tempfile.mkdtemp(prefix="fxh-bench-train-")
    exe = [sys.executable, "-m", "fxh_cli.data"]
    subprocess.run(exe + ["synth", f"{work}/c", "--subjects", args.subjects, "--sentences", args.sentences,
                          "--seconds", str(args.seconds), "--quiet", "--no-gaps"],
                   check=True, stdout=subprocess.DEVNULL)
    subprocess.run(exe + ["prepare", *sorted(glob.glob(f"{work}/c/*.tgz")), "-o", f"{work}/d", "--quiet"], check=True,
                   stdout=subprocess.DEVNULL)
    ds = PreparedDataset(f"{work}/d")
    keys = ds.split("train")
    subjects = sorted({ds[k].subject for k in keys}, key=natural_key)
    # the upstream layout: float64 (T, 3V) .npy per sequence; audio and templates in memory
    os.makedirs(f"{work}/up/vertices_npy")
    meta = {}
    for k in keys:
        s = ds[k]
        np.save(f"{work}/up/vertices_npy/{k}.npy", np.asarray(s.vertices, np.float64).reshape(len(s.vertices), -1))
        meta[k] = {"audio": np.array(s.audio), "template": np.array(s.template), "subject": s.subject,
                   "emotion": s.emotion}
    frames = sum(ds[k].vertices.shape[0] for k in keys)
    print(f"machine: {machine()}; torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"corpus: SYNTHETIC, {len(keys)} training sequences, {frames} frames (~{args.seconds} s each), "
          f"{ds.manifest['vertices']} vertices; encoder {args.encoder}")
    loss_fn = nn.HuberLoss()
    runs = {}
    for name in ("fxh", "upstream"):
        torch.manual_seed(0)
        model = FaceXHuBERT(ModelConfig(ds.manifest["vertices"], subjects, encoder=args.encoder),
                            pretrained=False).train()
        opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-4)
        runs[name] = (lambda m=model, o=opt: epoch_fxh(m, ds, keys, subjects, o, loss_fn)) if name == "fxh" else \
            (lambda m=model, o=opt: epoch_upstream(m, f"{work}/up", keys, meta, subjects, o, loss_fn))
        runs[name]()  # warm-up: page cache, allocator
    times = {name: [] for name in runs}
    for _ in range(args.epochs):  # interleaved, so drift in the machine's speed hits both alike
        for name, run in runs.items():
            times[name].append(run())
    results = {name: min(t) for name, t in times.items()}
    print(f"(1) seconds per epoch: fxh {results['fxh']:.2f} s, upstream loop {results['upstream']:.2f} s; "
          f"upstream / fxh = {results['upstream'] / results['fxh']:.2f}x")
    torch.manual_seed(0)
    base = FaceXHuBERT(ModelConfig(ds.manifest["vertices"], subjects), pretrained=False).eval()  # hubert-base config
    template = ds.template(subjects[0])
    t = time.perf_counter()
    r = predict_file(base, SPEECH_WAV, f"{work}/pred.npy", template, ds.stats(subjects[0]), 0, 0)
    secs = time.perf_counter() - t
    print(f"(2) prediction, hubert-base architecture on CPU: {secs:.2f} s for {r['seconds']:.2f} s of audio = "
          f"{secs / r['seconds']:.3f} s per second of audio ({r['seconds'] / secs:.1f}x real time)")
    import shutil

    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
