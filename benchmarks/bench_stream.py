"""Benchmark: streaming inference (fxh_model.inference.stream) against offline prediction (predict_file,
fxh-predict's 20 s windows with 2 s of context) with the hubert-base architecture on the CPU, on torch
and on onnxruntime (the model exported by fxh_model.export.onnx, at the graph optimisation levels asked
for, and int8 dynamically quantised).

The model: hubert-base's architecture with random weights (no download here), the GRU as PyTorch
initialises it and the output layer seeded N(0, ``--fc-std``) instead of zero (a zero layer would
output the template whatever the audio), on BIWI's 23,370 vertices, one normalised unit = 1 mm.
The recording: the speech fixture looped to ``--seconds``, at 16 kHz, fed to the stream in
``--piece-ms`` pieces as a live source would deliver it (as fast as it is taken, not paced).

Per backend and chunk/look-ahead/context setting: the compute per encoder pass (the wall time of each
``feed`` that emits frames: mean, median, 95th percentile, max), the real-time factor (all compute /
audio seconds; and the CPU time of all threads per audio second, which a busy machine inflates less
than the wall time), the latency bound (chunk + look-ahead), the first frame (seconds from the stream's
start until the first frame is out) and the worst latency (the most any frame waits after its own audio
has arrived: the bound plus compute, with each pass run once its audio has arrived in real time and the
previous pass is done, so a pass slower than a chunk delays the next), and the deviation from offline
(torch; max and mean |Δ| over every vertex of every frame, mm and as a fraction of the motion's RMS),
with the running audio moments and, to separate the causes, with the whole recording's moments given
(``--fixed``: for which settings; the first backend). For int8, its accuracy cost: the deviation from
the float ONNX model's stream of the same setting. For scale: the deviation between offline's 20 s
windows and one pass over the whole recording.

    python benchmarks/bench_stream.py [--seconds 30] [--threads 2] [--settings 1.0:0.5:2.0,0.2:0.2:1.0]
        [--backends torch,onnx] [--optimization disable,basic,extended,all] [--int8 MatMul+Gemm | '']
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


def stream(m, samples, template, piece, chunk_s, lookahead_s, context_s, moments, reference, keep=None,
           against=None) -> dict:
    """Stream ``samples`` in ``piece``-sample pieces; compare each emitted frame with ``reference``
    (offline's (T, V, 3), memory-mapped) as it comes, and with ``against`` (another stream's, where
    given); ``keep``: a (T, V, 3) array to write the frames into. The latencies are those of a live
    source delivering the pieces in real time, each pass run when its audio has arrived and the
    previous pass is done (the measured compute times, queued)."""
    p = StreamingPredictor(m, template, MM, 0, 0, chunk_s=chunk_s, lookahead_s=lookahead_s, context_s=context_s,
                           moments=moments)
    passes, worst, total, at, cpu = [], 0.0, 0.0, 0, time.process_time()
    other = [0.0, 0.0]
    free, first, latest = 0.0, None, 0.0  # when the previous pass is done; the first frame out; the worst latency

    def compare(frames):
        nonlocal worst, total, at
        d = np.abs(frames - reference[at:at + len(frames)])
        worst, total = max(worst, float(d.max())), total + float(d.sum(dtype=np.float64))
        if against is not None:
            d = np.abs(frames - against[at:at + len(frames)])
            other[0], other[1] = max(other[0], float(d.max())), other[1] + float(d.sum(dtype=np.float64))
        if keep is not None:
            keep[at:at + len(frames)] = frames
        at += len(frames)

    def queued(start_frame, arrived_s, compute_s):
        nonlocal free, first, latest
        free = max(free, arrived_s) + compute_s
        first = free if first is None else first
        latest = max(latest, free - (start_frame + 1) / p.fps)  # the group's first frame waited longest

    for i in range(0, len(samples), piece):
        start_frame = p.emitted
        t = time.perf_counter()
        frames = p.feed(samples[i:i + piece])
        if len(frames):
            passes.append(time.perf_counter() - t)
            queued(start_frame, p.received / 16000, passes[-1])
            compare(frames)
    start_frame = p.emitted
    t = time.perf_counter()
    compare(p.finish())
    passes.append(time.perf_counter() - t)  # the tail: one or more passes
    queued(start_frame, len(samples) / 16000, passes[-1])
    if at != len(reference):
        raise RuntimeError(f"streamed {at} frames, offline {len(reference)}")
    return {"passes": np.array(passes), "max": worst, "mean": total / reference.size, "latency": p.latency_s,
            "first": first, "worst": latest, "other": (other[0], other[1] / reference.size),
            "cpu": time.process_time() - cpu}


def backends(m, args, tmp) -> list[tuple[str, object]]:
    """(name, model) of each backend asked for: torch, and the model exported to ONNX run on onnxruntime
    at each graph optimisation level asked for, and int8-quantised (dynamic) where asked."""
    out = [("torch", m)] if "torch" in args.backends else []
    if "onnx" not in args.backends:
        return out
    from fxh_model.export.onnx import write_graph
    from fxh_model.inference.onnx import OnnxModel

    graph = os.path.join(tmp, "model.onnx")
    t = time.perf_counter()
    write_graph(m, graph)
    print(f"exported to ONNX in {time.perf_counter() - t:.0f} s ({os.path.getsize(graph) / 1e6:.0f} MB)")
    graphs = [("onnx", graph)]
    if args.int8:
        from onnxruntime.quantization import QuantType, quantize_dynamic

        int8 = os.path.join(tmp, "model.int8.onnx")
        t = time.perf_counter()
        quantize_dynamic(graph, int8, weight_type=QuantType.QInt8, op_types_to_quantize=args.int8.split("+"))
        print(f"int8 dynamic quantisation ({args.int8}) in {time.perf_counter() - t:.0f} s "
              f"({os.path.getsize(int8) / 1e6:.0f} MB)")
        graphs.append(("onnx int8", int8))
    for name, path in graphs:
        for level in args.optimization.split(","):
            out.append((f"{name} ({level})", OnnxModel(path, threads=args.threads, optimization=level, terms=m.cfg)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="recording length (the fixture looped)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads and onnxruntime intra-op threads")
    ap.add_argument("--settings", default="1.0:0.5:2.0,0.5:0.3:1.0,0.2:0.2:1.0,0.2:0.1:0.5,0.12:0.12:0.5",
                    help="comma-separated chunk_s:lookahead_s:context_s")
    ap.add_argument("--backends", default="torch,onnx", help="comma-separated: torch, onnx")
    ap.add_argument("--optimization", default="all",
                    help="onnxruntime graph optimisation levels, comma-separated: disable, basic, extended, all")
    ap.add_argument("--int8", default="MatMul+Gemm", metavar="OPS",
                    help="also the int8 dynamic quantisation (onnxruntime.quantization.quantize_dynamic) of these "
                         "+-separated op types (MatMul+Gemm; add Conv, GRU); '' for none")
    ap.add_argument("--piece-ms", type=float, default=20.0, help="audio per feed call, ms")
    ap.add_argument("--fc-std", type=float, default=3.0, help="std of the seeded random output layer (~1 mm RMS)")
    ap.add_argument("--fixed", choices=("first", "all", "none"), default="first",
                    help="which settings also run with the whole recording's moments (the first backend)")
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
        os.remove(one["npy"])
        frames = len(reference)
        need = round(frames * m.samples_per_frame())
        fixed = Moments.of(np.pad(samples, (0, max(0, need - n)))[:need])
        print(f"recording {args.seconds:g} s, {frames} frames, fed in {args.piece_ms:g} ms pieces; offline "
              f"(predict_file, torch, 20 s windows, 2 s context): {offline_s:.1f} s, real-time factor "
              f"{offline_s / args.seconds:.2f}; motion RMS {rms:.3f} mm (decoder N(0, {args.fc_std:g})); offline's "
              f"windows against one pass: max / mean abs {windows}")
        runs = backends(m, args, tmp)
        float_onnx = np.lib.format.open_memmap(os.path.join(tmp, "float.npy"), "w+", np.float32, reference.shape) \
            if any(name.startswith("onnx int8") for name, _ in runs) else None
        print("| backend | chunk s | look-ahead s | context s | passes | per pass mean / median / p95 / max s "
              "| real-time factor | CPU s / audio s | latency bound s | first frame s | worst latency s "
              "| running moments: max / mean abs mm (mean / RMS) | offline moments: max / mean abs mm "
              "| int8 against float: max / mean abs mm |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        settings = args.settings.split(",")
        for setting in settings:
            chunk_s, lookahead_s, context_s = (float(x) for x in setting.split(":"))
            piece = int(args.piece_ms * 16)
            for b, (name, backend) in enumerate(runs):
                int8 = name.startswith("onnx int8")
                keep = float_onnx if name.startswith("onnx (") and float_onnx is not None else None
                r = stream(backend, samples, template, piece, chunk_s, lookahead_s, context_s, None, reference,
                           keep=keep, against=float_onnx if int8 else None)
                p = r["passes"]
                cells = [name, f"{chunk_s:g}", f"{lookahead_s:g}", f"{context_s:g}", str(len(p)),
                         f"{p.mean():.3f} / {np.median(p):.3f} / {np.percentile(p, 95):.3f} / {p.max():.3f}",
                         f"{p.sum() / args.seconds:.2f}", f"{r['cpu'] / args.seconds:.2f}", f"{r['latency']:.2f}",
                         f"{r['first']:.2f}", f"{r['worst']:.2f}",
                         f"{r['max']:.4f} / {r['mean']:.5f} ({r['mean'] / rms:.2%})"]
                if b or args.fixed == "none" or args.fixed == "first" and setting != settings[0]:
                    cells.append("—")
                else:
                    f = stream(backend, samples, template, piece, chunk_s, lookahead_s, context_s, fixed, reference)
                    cells.append(f"{f['max']:.4f} / {f['mean']:.5f} ({f['mean'] / rms:.2%})")
                cells.append(f"{r['other'][0]:.4f} / {r['other'][1]:.5f}" if int8 else "—")
                print("| " + " | ".join(cells) + " |", flush=True)
        del reference, float_onnx
    print(f"load average after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
