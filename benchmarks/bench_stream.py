"""Benchmark: streaming inference (fxh_model.inference.stream) against offline prediction (predict_file,
fxh-predict's 20 s windows with 2 s of context) with the hubert-base architecture on the CPU.

The model: hubert-base's architecture with random weights (no download here), the GRU as PyTorch
initialises it and the output layer seeded N(0, ``--fc-std``) instead of zero (a zero layer would
output the template whatever the audio), on BIWI's 23,370 vertices, one normalised unit = 1 mm.
The recording: the speech fixture looped to ``--seconds``, at 16 kHz, fed to the stream in
``--piece-ms`` pieces as a live source would deliver it (as fast as it is taken, not paced).

Per chunk/look-ahead setting: the compute per encoder pass (the wall time of each ``feed`` that
emits frames: mean, median, 95th percentile, max), the real-time factor (all compute / audio
seconds), the latency bound (chunk + look-ahead) and the worst latency seen (bound + the slowest
pass), and the deviation from offline (max and mean |Δ| over every vertex of every frame, mm and
as a fraction of the motion's RMS), with the running audio moments and, to separate the causes,
with the whole recording's moments given (``--fixed``: for which settings). For scale: the same
deviation between offline's 20 s windows and one pass over the whole recording.

    python benchmarks/bench_stream.py [--seconds 60] [--threads 2] [--settings 1.0:0.5:2.0,0.5:0.3:1.0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np
import soundfile as sf
import torch

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

from fxh_data.assets import SPEECH_WAV  # noqa: E402
from fxh_data.corpora.biwi import SUBJECTS  # noqa: E402
from fxh_data.io.audio import decode_audio  # noqa: E402
from fxh_data.prepare.normalize import SubjectStats  # noqa: E402
from fxh_model.inference.predict import predict_file  # noqa: E402
from fxh_model.inference.stream import Moments, StreamingPredictor  # noqa: E402
from fxh_model.network.encoder import DEFAULT_ENCODER  # noqa: E402
from fxh_model.network.facexhubert import FaceXHuBERT, ModelConfig  # noqa: E402

BIWI_VERTICES = 23_370
MM = SubjectStats("faceXhubert", np.zeros(3), np.ones(3))  # normalised units read as mm


def model(fc_std: float) -> FaceXHuBERT:
    torch.manual_seed(0)
    m = FaceXHuBERT(ModelConfig(n_vertices=BIWI_VERTICES, subjects=list(SUBJECTS), encoder=DEFAULT_ENCODER),
                    pretrained=False)
    torch.nn.init.normal_(m.fc.weight, std=fc_std)
    return m.eval()


def stream(m, samples, template, piece, chunk_s, lookahead_s, context_s, moments, reference) -> dict:
    """Stream ``samples`` in ``piece``-sample pieces; compare each emitted frame with ``reference``
    (offline's (T, V, 3), memory-mapped) as it comes."""
    p = StreamingPredictor(m, template, MM, 0, 0, chunk_s=chunk_s, lookahead_s=lookahead_s, context_s=context_s,
                           moments=moments)
    passes, worst, total, at = [], 0.0, 0.0, 0

    def compare(frames):
        nonlocal worst, total, at
        d = np.abs(frames - reference[at:at + len(frames)])
        worst, total, at = max(worst, float(d.max())), total + float(d.sum(dtype=np.float64)), at + len(frames)

    for i in range(0, len(samples), piece):
        t = time.perf_counter()
        frames = p.feed(samples[i:i + piece])
        if len(frames):
            passes.append(time.perf_counter() - t)
            compare(frames)
    t = time.perf_counter()
    compare(p.finish())
    passes.append(time.perf_counter() - t)  # the tail: one or more passes
    if at != len(reference):
        raise RuntimeError(f"streamed {at} frames, offline {len(reference)}")
    return {"passes": np.array(passes), "max": worst, "mean": total / reference.size, "latency": p.latency_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="recording length (the fixture looped)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    ap.add_argument("--settings", default="1.0:0.5:2.0,0.5:0.3:1.0,2.0:1.0:4.0",
                    help="comma-separated chunk_s:lookahead_s:context_s")
    ap.add_argument("--piece-ms", type=float, default=20.0, help="audio per feed call, ms")
    ap.add_argument("--fc-std", type=float, default=3.0, help="std of the seeded random output layer (~1 mm RMS)")
    ap.add_argument("--fixed", choices=("first", "all", "none"), default="first",
                    help="which settings also run with the whole recording's moments")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {machine()}; torch {torch.__version__}, {torch.get_num_threads()} threads; "
          f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} (shared machine)")
    with open(SPEECH_WAV, "rb") as f:
        speech = decode_audio(f.read(), SPEECH_WAV)[0]
    n = int(args.seconds * 16000)
    samples = np.tile(speech, -(-n // len(speech)))[:n]
    m = model(args.fc_std)
    template = np.zeros((BIWI_VERTICES, 3), np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        wav = os.path.join(tmp, "speech.wav")
        sf.write(wav, samples, 16000, subtype="FLOAT")
        t = time.perf_counter()
        with torch.no_grad():
            written = predict_file(m, wav, os.path.join(tmp, "offline.npy"), template, MM, 0, 0)
        offline_s = time.perf_counter() - t
        reference = np.load(written["npy"], mmap_mode="r")
        rms = float(np.sqrt(np.mean(np.square(reference, dtype=np.float64))))
        with torch.no_grad():
            one = predict_file(m, wav, os.path.join(tmp, "one.npy"), template, MM, 0, 0, window_s=args.seconds + 1)
        d = np.abs(np.load(one["npy"], mmap_mode="r") - reference)
        windows = f"{float(d.max()):.4f} / {float(d.mean(dtype=np.float64)):.5f} mm"
        del d
        frames = len(reference)
        need = round(frames * m.samples_per_frame())
        fixed = Moments.of(np.pad(samples, (0, max(0, need - n)))[:need])
        print(f"recording {args.seconds:g} s, {frames} frames, fed in {args.piece_ms:g} ms pieces; offline "
              f"(predict_file, 20 s windows, 2 s context): {offline_s:.1f} s, real-time factor "
              f"{offline_s / args.seconds:.2f}; motion RMS {rms:.3f} mm (decoder N(0, {args.fc_std:g})); offline's "
              f"windows against one pass: max / mean abs {windows}")
        print("| chunk s | look-ahead s | context s | passes | per pass mean / median / p95 / max s | real-time factor "
              "| latency bound s | worst latency s | running moments: max / mean abs mm (mean / RMS) "
              "| offline moments: max / mean abs mm |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for setting in args.settings.split(","):
            chunk_s, lookahead_s, context_s = (float(x) for x in setting.split(":"))
            piece = int(args.piece_ms * 16)
            r = stream(m, samples, template, piece, chunk_s, lookahead_s, context_s, None, reference)
            p = r["passes"]
            cells = [f"{chunk_s:g}", f"{lookahead_s:g}", f"{context_s:g}", str(len(p)),
                     f"{p.mean():.3f} / {np.median(p):.3f} / {np.percentile(p, 95):.3f} / {p.max():.3f}",
                     f"{p.sum() / args.seconds:.2f}", f"{r['latency']:.2f}", f"{r['latency'] + p.max():.2f}",
                     f"{r['max']:.4f} / {r['mean']:.5f} ({r['mean'] / rms:.2%})"]
            if args.fixed == "none" or args.fixed == "first" and setting != args.settings.split(",")[0]:
                cells.append("—")
            else:
                f = stream(m, samples, template, piece, chunk_s, lookahead_s, context_s, fixed, reference)
                cells.append(f"{f['max']:.4f} / {f['mean']:.5f} ({f['mean'] / rms:.2%})")
            print("| " + " | ".join(cells) + " |", flush=True)
        del reference
    print(f"load average after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
