"""Benchmark: fxh-data prepare against (a) the floor and (b) the upstream path, same machine, same run.

(a) floor: read and inflate every input byte once (ISA-L, one core), doing nothing else.
(b) upstream (FaceXHuBERT's recipe, recreated faithfully): extract every tar to disk, write each
    .vl as a CSV with an x,y,z header (its MATLAB step), then per sequence read each CSV with
    pandas and np.append it frame by frame into a float64 array, save .npy, then normalise in a
    second pass. (b) runs on a subset of sequences and is extrapolated per frame (per byte for
    the extraction), because it is far too slow to run whole.

Figures are extrapolated to full BIWI by frames: 1,088 sequences × ~161.6 frames (CodeTalker
issue #25: 24 sequences, 3,879 frames) ≈ 175,800 frames of 23,370 vertices.

    python benchmarks/bench_prepare.py [--sentences 1-3,41-43] [--seconds 4] [--upstream-seqs 3]
"""

from __future__ import annotations

import argparse
import glob
import gzip
import json
import os
import platform
import shutil
import subprocess
import sys
import tarfile
import tempfile
import threading
import time

import numpy as np

FULL_BIWI_FRAMES = 1088 * 3879 / 24


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import isal
    import psutil

    mem = psutil.virtual_memory().total / 2**30
    return (f"{cpu}; {os.cpu_count()} cores; {mem:.0f} GiB RAM; {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}; numpy {np.__version__}; isal {isal.__version__}")


def peak_rss_of(cmd: list[str]) -> tuple[float, float]:
    """Run ``cmd``; returns (seconds, peak RSS in MiB summed over the process tree)."""
    import psutil

    start = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ps = psutil.Process(proc.pid)
    peak = 0
    done = threading.Event()

    def sample():
        nonlocal peak
        while not done.is_set():
            try:
                procs = [ps] + ps.children(recursive=True)
                peak = max(peak, sum(p.memory_info().rss for p in procs if p.is_running()))
            except psutil.Error:
                pass
            time.sleep(0.02)

    t = threading.Thread(target=sample, daemon=True)
    t.start()
    _, err = proc.communicate()
    done.set()
    t.join()
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed: {err.decode()[-2000:]}")
    return time.perf_counter() - start, peak / 2**20


def floor_isal(archives: list[str]) -> float:
    from isal import igzip

    start = time.perf_counter()
    for a in archives:
        with open(a, "rb") as raw, igzip.IGzipFile(fileobj=raw) as f:
            while f.read(1 << 20):
                pass
    return time.perf_counter() - start


def floor_zlib(archives: list[str]) -> float:
    start = time.perf_counter()
    for a in archives:
        with gzip.open(a, "rb") as f:
            while f.read(1 << 20):
                pass
    return time.perf_counter() - start


def floor_rapidgzip(archives: list[str], threads: int) -> float | None:
    try:
        import rapidgzip
    except ImportError:
        return None
    start = time.perf_counter()
    for a in archives:
        with rapidgzip.open(a, parallelization=threads) as f:
            while f.read(4 << 20):
                pass
    return time.perf_counter() - start


def upstream(archives: list[str], n_seqs: int, work: str) -> dict:
    """The upstream path on the first faces archive; returns per-byte and per-frame costs."""
    import pandas as pd

    faces = [a for a in archives if os.path.basename(a).startswith("faces")][0]
    rest = [a for a in archives if os.path.basename(a) == "rest.tgz"][0]
    t0 = time.perf_counter()
    with tarfile.open(faces) as tf:
        tf.extractall(work, filter="data")
    with tarfile.open(rest) as tf:
        tf.extractall(work, filter="data")
    extract_s = time.perf_counter() - t0
    extract_bytes = os.path.getsize(faces) + os.path.getsize(rest)
    seq_tars = sorted(glob.glob(os.path.join(work, "faces", "*", "*.tar")))[:n_seqs]
    frames_total = 0
    t_inner = t_csv = t_read = t_norm = 0.0
    for seq_tar in seq_tars:
        subject = os.path.basename(os.path.dirname(seq_tar))
        folder = seq_tar[:-4]
        t = time.perf_counter()
        with tarfile.open(seq_tar) as tf:
            tf.extractall(folder, filter="data")
        t_inner += time.perf_counter() - t
        vls = glob.glob(os.path.join(folder, "**", "*.vl"), recursive=True)
        t = time.perf_counter()
        for vl in vls:  # MATLAB step: each .vl → CSV with an x,y,z header
            with open(vl, "rb") as f:
                n = np.frombuffer(f.read(4), "<u4")[0]
                v = np.frombuffer(f.read(), "<f4").reshape(n, 3)
            np.savetxt(vl[:-3] + ".csv", v, delimiter=",", header="x,y,z", comments="", fmt="%.7g")
        t_csv += time.perf_counter() - t
        t = time.perf_counter()
        data = np.array([])
        for csv in sorted(glob.glob(os.path.join(folder, "**", "*.csv"), recursive=True)):
            frame = pd.read_csv(csv).to_numpy(dtype=np.float64).reshape(1, -1)
            data = frame if data.size == 0 else np.append(data, frame, axis=0)
        np.save(folder + ".npy", data)
        t_read += time.perf_counter() - t
        t = time.perf_counter()  # second pass: FaceXHuBERT's vertex_process.py
        tmpl = pd.read_csv(vls[0][:-3] + ".csv").to_numpy(dtype=np.float64)  # stands in for <S>.obj
        seq = np.load(folder + ".npy").reshape(len(vls), -1, 3)
        seq = (seq - tmpl.mean(0)) / (tmpl.max(0) - tmpl.min(0))
        np.save(folder + ".npy", seq.reshape(len(vls), -1))
        t_norm += time.perf_counter() - t
        frames_total += len(vls)
        del subject
    per_frame = (t_inner + t_csv + t_read + t_norm) / frames_total
    return {"extract_s": extract_s, "extract_bytes": extract_bytes, "frames": frames_total,
            "per_frame_s": per_frame, "inner_tar_s": t_inner, "csv_s": t_csv, "read_s": t_read, "normalise_s": t_norm}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", default="14")
    ap.add_argument("--sentences", default="1-3,41-43")
    ap.add_argument("--seconds", type=float, default=6.5, help="mean sequence duration (BIWI: ~6.5 s)")
    ap.add_argument("--upstream-seqs", type=int, default=3)
    ap.add_argument("--work", default=None, help="scratch folder (default: a temp dir)")
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()
    work = args.work or tempfile.mkdtemp(prefix="fxh-bench-")
    exe = [sys.executable, "-m", "fxh_cli.data"]
    print(f"machine: {machine()}")
    corpus = os.path.join(work, "corpus")
    if not glob.glob(os.path.join(corpus, "*.tgz")):
        subprocess.run(exe + ["synth", corpus, "--subjects", args.subjects, "--sentences", args.sentences,
                              "--seconds", str(args.seconds), "--quiet"], check=True)
    archives = sorted(glob.glob(os.path.join(corpus, "*.tgz")))
    in_bytes = sum(os.path.getsize(a) for a in archives)
    res: dict = {"machine": machine(), "input_bytes": in_bytes}

    for name, jobs in (("prepare_jobs1", 1), ("prepare_jobs2", 2)):
        out = os.path.join(work, name)
        shutil.rmtree(out, ignore_errors=True)
        subprocess.run(["sync"])
        secs, rss = peak_rss_of(exe + ["prepare", *archives, "-o", out, "--jobs", str(jobs), "--quiet"])
        res[name] = {"seconds": secs, "peak_rss_mib": rss}
    manifest = json.load(open(os.path.join(work, "prepare_jobs2", "manifest.json")))
    frames = sum(s["frames"] for s in manifest["samples"])
    res["frames"] = frames
    res["sequences"] = len(manifest["samples"])
    res["floor_isal_s"] = floor_isal(archives)
    res["floor_zlib_s"] = floor_zlib(archives)
    res["floor_rapidgzip2_s"] = floor_rapidgzip(archives, 2)
    up_dir = os.path.join(work, "upstream")
    shutil.rmtree(up_dir, ignore_errors=True)
    up = upstream(archives, args.upstream_seqs, up_dir)
    shutil.rmtree(up_dir, ignore_errors=True)
    res["upstream"] = up
    upstream_s = up["extract_s"] * in_bytes / up["extract_bytes"] + up["per_frame_s"] * frames
    res["upstream_extrapolated_s"] = upstream_s

    p1, p2 = res["prepare_jobs1"]["seconds"], res["prepare_jobs2"]["seconds"]
    scale = FULL_BIWI_FRAMES / frames
    print(f"corpus: SYNTHETIC BIWI format, {args.subjects} subjects, sentences {args.sentences}, "
          f"~{args.seconds} s each: {res['sequences']} sequences, {frames} frames, {in_bytes / 1e9:.2f} GB compressed")
    print(f"(a) floor, inflate only: ISA-L 1 core {res['floor_isal_s']:.1f} s | zlib 1 core {res['floor_zlib_s']:.1f} s"
          + (f" | rapidgzip 2 threads {res['floor_rapidgzip2_s']:.1f} s" if res["floor_rapidgzip2_s"] else ""))
    print(f"(b) upstream path: {upstream_s:.0f} s extrapolated (extract {up['extract_s']:.1f} s for "
          f"{up['extract_bytes'] / 1e6:.0f} MB; {up['per_frame_s'] * 1e3:.1f} ms/frame over {up['frames']} frames: "
          f"inner tar {up['inner_tar_s']:.1f} s, CSV {up['csv_s']:.1f} s, pandas+np.append {up['read_s']:.1f} s, "
          f"normalise {up['normalise_s']:.1f} s)")
    print(f"fxh prepare --jobs 1: {p1:.1f} s, peak RSS {res['prepare_jobs1']['peak_rss_mib']:.0f} MiB")
    print(f"fxh prepare --jobs 2: {p2:.1f} s, peak RSS {res['prepare_jobs2']['peak_rss_mib']:.0f} MiB")
    print(f"ratios: upstream / prepare(jobs 2) = {upstream_s / p2:.0f}x (target >= 100x); "
          f"prepare(jobs 2) / floor(ISA-L) = {p2 / res['floor_isal_s']:.2f} (target <= 1.5); "
          f"prepare(jobs 2) / floor(zlib) = {p2 / res['floor_zlib_s']:.2f}")
    print(f"full BIWI (~{FULL_BIWI_FRAMES:,.0f} frames, x{scale:.1f}): prepare --jobs 2 ~{p2 * scale / 60:.1f} min, "
          f"floor ~{res['floor_isal_s'] * scale / 60:.1f} min, upstream ~{upstream_s * scale / 3600:.1f} h")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
