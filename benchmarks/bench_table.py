"""Benchmark: fxh-data prepare --from table, time against the number of rows.

Each table lists N recordings of tiny data (a few vertices, a few frames: one .npy per row, a
short wav, one template per subject), so that what is timed is bookkeeping, not decoding:

- the table corpus' own (planning: the source rate and every task; then every listing part staged
  into a sink that stages nothing), in this process: what was quadratic in the rows (each part
  parsed the whole table again);
- the whole ``prepare`` command, in a subprocess: the engine's per-row work too (a marker, staged
  files and their fsyncs, the plan, shards and manifest).

Linear means the time per row stays roughly constant as N grows; each ratio column is a size's
time per row over the smallest size's.

    python benchmarks/bench_table.py [--rows 1000,5000,20000] [--jobs 2] [--dir /dev/shm]
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import soundfile as sf

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

VERTICES = 5
FRAMES = 4
FPS = 25
ROWS_PER_SUBJECT = 100


def write_table(folder: str, rows: int, seed: int = 0) -> str:
    """A table of ``rows`` recordings under ``folder``; returns the table's path."""
    rng = np.random.default_rng(seed)
    subjects = max(1, rows // ROWS_PER_SUBJECT)
    faces = "\n".join(f"f 1 {i} {i + 1}" for i in range(2, VERTICES))
    for s in range(subjects):
        template = rng.normal(0, 50, (VERTICES, 3))
        with open(os.path.join(folder, f"S{s:04d}.obj"), "w") as f:
            f.write("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in template.tolist()) + faces + "\n")
    os.makedirs(os.path.join(folder, "frames"))
    os.makedirs(os.path.join(folder, "audio"))
    samples = FRAMES * 16000 // FPS
    buf = io.BytesIO()
    sf.write(buf, (rng.standard_normal(samples) * 3000).astype(np.int16), 16000, subtype="PCM_16", format="WAV")
    wav = buf.getvalue()
    path = os.path.join(folder, "LIST.csv")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["subject", "sequence", "frames", "audio", "template", "fps"])
        for r in range(rows):
            subject = f"S{r % subjects:04d}"
            seq = f"seq{r:06d}"
            np.save(os.path.join(folder, "frames", f"{seq}.npy"),
                    rng.normal(0, 50, (FRAMES, VERTICES, 3)).astype(np.float32))
            with open(os.path.join(folder, "audio", f"{seq}.wav"), "wb") as a:
                a.write(wav)
            w.writerow([subject, seq, f"frames/{seq}.npy", f"audio/{seq}.wav", f"{subject}.obj", FPS])
    return path


class NullSink:
    """A Sink that stages nothing: what is left of a part is the corpus' own work (its row, its
    files' kinds and names), the bookkeeping that was quadratic."""

    def problem(self, source, message, reason, entry=None) -> None:
        raise RuntimeError(f"{source}: {message}")  # the benchmark's tables have no bad row

    def ignore(self, label) -> None:
        pass

    def read_input(self, path, label) -> bytes:
        return b""

    def stage_file(self, entry, label, data) -> None:
        pass

    def stage_frames(self, entry, label, frames, container) -> None:
        pass


def bookkeeping_seconds(table: str) -> tuple[float, float, int]:
    """(planning seconds: the source rate and every task, staging seconds: every listing part
    staged into a NullSink, parts), in this process."""
    from fxh_data.corpora import get_corpus
    from fxh_data.prepare.stage import plan_tasks

    corpus = get_corpus("table")
    start = time.perf_counter()
    corpus.source_rate([table])
    plan = plan_tasks([table], corpus)
    planned = time.perf_counter()
    parts = [t for t in plan.tasks if t.kind == "listing"]
    for task in parts:
        corpus.stage_listing(task.part, task.listing(), NullSink())
    return planned - start, time.perf_counter() - planned, len(parts)


def prepare_seconds(table: str, out: str, jobs: int) -> float:
    cmd = [sys.executable, "-m", "fxh_cli.data", "prepare", "--from", "table", table, "-o", out, "-j", str(jobs),
           "--quiet"]
    start = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    seconds = time.perf_counter() - start
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.decode()[-2000:]}")
    return seconds


def filesystem(path: str) -> str:
    """The type of the file system ``path`` lies on (from /proc/mounts), or 'unknown'."""
    best, kind = "", "unknown"
    try:
        for line in open("/proc/mounts"):
            mount, fs = line.split()[1:3]
            if (os.path.realpath(path) + "/").startswith(mount.rstrip("/") + "/") and len(mount) > len(best):
                best, kind = mount, fs
    except OSError:
        pass
    return kind


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", default="1000,5000,20000", help="table sizes, comma-separated")
    ap.add_argument("--jobs", type=int, default=2, help="prepare's -j")
    ap.add_argument("--dir", default=None, help="where the tables and datasets are written (default: the system's "
                    "temporary folder; /dev/shm leaves out the disk's fsync time)")
    args = ap.parse_args()
    sizes = [int(n) for n in args.rows.split(",")]
    print(f"machine: {machine()}")
    where = args.dir or tempfile.gettempdir()
    print(f"in {where} ({filesystem(where)}); prepare --from table -j {args.jobs}; rows of {FRAMES} frames × "
          f"{VERTICES} vertices (.npy), {FRAMES / FPS:.2f} s wav, {ROWS_PER_SUBJECT} rows per subject")
    print("plan: source rate + plan_tasks; parts: every listing part staged into a sink that stages nothing "
          "(both in this process); prepare: the whole command, a subprocess")
    print(f"{'rows':>7} {'plan s':>7} {'parts s':>8} {'rows/s':>8} {'µs/row':>7} {'ratio':>6} | "
          f"{'prepare s':>9} {'rows/s':>7} {'ms/row':>7} {'ratio':>6}")
    base = None
    for n in sizes:
        folder = tempfile.mkdtemp(prefix="fxh-bench-table-", dir=args.dir)
        try:
            table = write_table(folder, n)
            plan, parts, count = bookkeeping_seconds(table)
            assert count == n + max(1, n // ROWS_PER_SUBJECT)  # a part per row and per template
            seconds = prepare_seconds(table, os.path.join(folder, "out"), args.jobs)
        finally:
            shutil.rmtree(folder)
        book, whole = (plan + parts) / n, seconds / n
        base = base or (book, whole)
        print(f"{n:>7} {plan:>7.2f} {parts:>8.2f} {1 / book:>8.0f} {book * 1e6:>7.0f} {book / base[0]:>6.2f} | "
              f"{seconds:>9.2f} {1 / whole:>7.0f} {whole * 1000:>7.2f} {whole / base[1]:>6.2f}", flush=True)


if __name__ == "__main__":
    main()
