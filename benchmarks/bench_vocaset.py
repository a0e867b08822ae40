"""Benchmark: fxh-data prepare --from vocaset against (a) the floor and (b) the upstream path,
same machine, same run.

(a) floor: read every input byte once (8 MiB blocks), doing nothing else.
(b) upstream (FaceFormer's vocaset/process_voca_data.py and its data loader, recreated): load the
    pickles, gather each sequence's rows out of the memory-mapped data_verts.npy frame by frame
    into a list, np.array + reshape + np.save per sequence, write each audio as a wav; then the
    loader's pass: np.load each .npy, take [::2], read each wav and resample it to 16 kHz (soxr
    here; upstream uses librosa, which is slower). No normalisation, no checksums.

The corpus is synthetic, in VOCASET's format (random FLAME-sized frames: the content does not
change the cost). Figures are extrapolated to full VOCASET by frames: 12 subjects × 40 sentences
at ~4.3 s (60 fps) ≈ 123,000 frames.

    python benchmarks/bench_vocaset.py [--subjects 12] [--sentences 8] [--seconds 4]
"""

from __future__ import annotations

import argparse
import os
import pickle
import shutil
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine, peak_rss_of  # noqa: E402

V = 5023
FULL_VOCASET_FRAMES = 123_000


def write_corpus(folder: str, subjects: int, sentences: int, seconds: float, seed: int = 0) -> int:
    """VOCASET as distributed, synthetic; returns the frame count (60 fps)."""
    from fxh_data.prepare.splits import VOCASET_SUBJECTS
    from fxh_data.prepare.stage import SYNTHETIC_MARKER

    rng = np.random.default_rng(seed)
    names = [s for part in VOCASET_SUBJECTS.values() for s in part][:subjects]
    base = rng.normal(0, 0.05, (V, 3))
    n = int(seconds * 60)
    total = len(names) * sentences * n
    verts = np.lib.format.open_memmap(os.path.join(folder, "data_verts.npy"), "w+", np.float32, (total, V, 3))
    index, audio, templates = {}, {}, {}
    row = 0
    for s in names:
        templates[s] = base + rng.normal(0, 0.002, base.shape)
        for k in range(1, sentences + 1):
            seq = f"sentence{k:02d}"
            verts[row:row + n] = (templates[s] + rng.normal(0, 0.001, (n, V, 3))).astype(np.float32)
            index.setdefault(s, {})[seq] = {f: row + f - 1 for f in range(1, n + 1)}
            pcm = (rng.standard_normal(int(22000 * n / 60)) * 3000).astype(np.int16)
            audio.setdefault(s, {})[seq] = {"audio": pcm, "sample_rate": 22000}
            row += n
    verts.flush()
    del verts
    for name, obj in (("subj_seq_to_idx.pkl", index), ("raw_audio_fixed.pkl", audio), ("templates.pkl", templates)):
        with open(os.path.join(folder, name), "wb") as f:
            pickle.dump(obj, f, protocol=2)
    with open(os.path.join(folder, SYNTHETIC_MARKER), "w") as f:  # prepare labels the dataset synthetic
        f.write('{"synthetic": true, "by": "benchmarks/bench_vocaset.py"}\n')
    faces = np.array([[0, i, i + 1] for i in range(1, V - 1)])
    with open(os.path.join(folder, "FLAME_sample.ply"), "w") as f:
        f.write(f"ply\nformat ascii 1.0\nelement vertex {V}\nproperty float x\nproperty float y\nproperty float z\n"
                f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
        f.writelines(f"{x} {y} {z}\n" for x, y, z in base)
        f.writelines(f"3 {a} {b} {c}\n" for a, b, c in faces)
    return total


def floor(folder: str) -> float:
    start = time.perf_counter()
    for name in sorted(os.listdir(folder)):
        with open(os.path.join(folder, name), "rb") as f:
            while f.read(8 << 20):
                pass
    return time.perf_counter() - start


def upstream(folder: str, work: str) -> float:
    import soundfile as sf
    import soxr

    start = time.perf_counter()
    verts = np.load(os.path.join(folder, "data_verts.npy"), mmap_mode="r")
    with open(os.path.join(folder, "raw_audio_fixed.pkl"), "rb") as f:
        raw_audio = pickle.load(f, encoding="latin1")  # the benchmark's own file: upstream's way
    with open(os.path.join(folder, "subj_seq_to_idx.pkl"), "rb") as f:
        index = pickle.load(f)
    os.makedirs(os.path.join(work, "vertices_npy"))
    os.makedirs(os.path.join(work, "wav"))
    for sub, seqs in index.items():
        for seq, frames in seqs.items():
            rows = [verts[i] for _, i in frames.items()]
            np.save(os.path.join(work, "vertices_npy", f"{sub}_{seq}.npy"), np.array(rows).reshape(-1, V * 3))
    for sub, seqs in raw_audio.items():
        for seq, rec in seqs.items():
            sf.write(os.path.join(work, "wav", f"{sub}_{seq}.wav"), rec["audio"], rec["sample_rate"])
    for name in sorted(os.listdir(os.path.join(work, "wav"))):  # the loader's pass
        x, rate = sf.read(os.path.join(work, "wav", name))
        soxr.resample(x, rate, 16000)
        np.load(os.path.join(work, "vertices_npy", name[:-3] + "npy"))[::2, :]
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=12)
    ap.add_argument("--sentences", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=4.0)
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="fxh-bench-voca-")
    try:
        corpus = os.path.join(tmp, "VOCASET")
        os.makedirs(corpus)
        frames = write_corpus(corpus, args.subjects, args.sentences, args.seconds)
        size = sum(os.path.getsize(os.path.join(corpus, n)) for n in os.listdir(corpus))
        print(f"machine: {machine()}")
        print(f"corpus: SYNTHETIC VOCASET format, {args.subjects} subjects x {args.sentences} sentences x "
              f"{args.seconds:g} s: {frames} frames at 60 fps, {size / 1e9:.2f} GB")
        t_floor = min(floor(corpus) for _ in range(2))
        t_up = upstream(corpus, os.path.join(tmp, "upstream"))
        shutil.rmtree(os.path.join(tmp, "upstream"))
        print(f"(a) floor, read every byte once: {t_floor:.1f} s")
        print(f"(b) upstream path (process_voca_data.py + loader pass): {t_up:.1f} s")
        times = {}
        for jobs in (1, 2):
            out = os.path.join(tmp, f"prepared{jobs}")
            t, rss = peak_rss_of([sys.executable, "-m", "fxh_cli.data", "prepare", "--from", "vocaset", corpus,
                                  "-o", out, "--jobs", str(jobs), "--quiet"])
            times[jobs] = t
            print(f"fxh prepare --from vocaset --jobs {jobs}: {t:.1f} s, peak RSS {rss:.0f} MiB")
            shutil.rmtree(out)
        scale = FULL_VOCASET_FRAMES / frames
        print(f"ratios: prepare(jobs 2) / upstream = {times[2] / t_up:.2f}; prepare(jobs 2) / floor = "
              f"{times[2] / t_floor:.1f}")
        print(f"full VOCASET (~{FULL_VOCASET_FRAMES:,} frames, x{scale:.1f}): "
              f"prepare --jobs 2 ~{times[2] * scale / 60:.1f} min, upstream ~{t_up * scale / 60:.1f} min")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
