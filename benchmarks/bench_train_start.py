"""Benchmark: how long ``fxh-train`` takes from its start to its first optimiser step, and how
many times one start parses the manifest and checks it against the JSON schema.

A prepared dataset of about 1,000 short sequences (a synthetic BIWI corpus: 13 subjects × 77
sentences, ~0.12 s each, float16; built once into ``--cache``, reused after) is trained with the
built-in tiny encoder (``--encoder tiny``: no download; frozen, a 16-unit GRU, the dataset's
default split) in a fresh process per run. That process wraps the manifest module's JSON parse
(``parse_json``; ``parse_manifest`` in trees before issue 20, where it did that job: every
manifest read goes through it) and ``jsonschema.Draft202012Validator.iter_errors`` (every schema
check: its outermost calls, since ``is_valid`` for a schema's ``if`` calls it again) to count
them, and exits at the first ``torch.optim.Adam.step``; the time is from just before the process
is started to that step (interpreter start and imports included).

``--baseline PYTHON`` names another tree's interpreter (its virtual environment's, with that
tree installed): its starts alternate with this interpreter's, so that drift in a shared
machine's speed hits both alike, and the medians and their ratio are printed. Each start runs in
an empty folder, so that it imports its own interpreter's installed code (printed):

    python benchmarks/bench_train_start.py [--cache ~/.cache/fxh-bench-train-start] [--runs 3]
                                           [--baseline /path/to/before/.venv/bin/python]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

SUBJECTS, SENTENCES, SECONDS = 13, 77, 0.12  # 1,001 sequences of 3 frames at 25 fps
TRAIN_ARGS = ["--encoder", "tiny", "--lr", "1e-3", "--freeze", "all", "--gru-hidden", "16", "--epochs", "1",
              "--device", "cpu", "--quiet"]

CHILD = r"""
import json, os, sys, time
import jsonschema
import fxh_data.dataset.manifest as manifest
counts, inside = {"parses": 0, "validations": 0}, []
name = "parse_json" if hasattr(manifest, "parse_json") else "parse_manifest"
parse, iter_errors = getattr(manifest, name), jsonschema.Draft202012Validator.iter_errors
def counted_parse(*a, **k):
    counts["parses"] += 1
    return parse(*a, **k)
def counted_iter_errors(self, *a, **k):  # a generator: counts the outermost calls only (is_valid, for a
    counts["validations"] += not inside  # schema's "if", calls iter_errors again inside one)
    inside.append(1)
    try:
        yield from iter_errors(self, *a, **k)
    finally:
        inside.pop()
setattr(manifest, name, counted_parse)
jsonschema.Draft202012Validator.iter_errors = counted_iter_errors
import torch
def first_step(self, *a, **k):
    print(json.dumps({"first_step": time.time(), "code": os.path.dirname(os.path.dirname(manifest.__file__)),
                      "torch": torch.__version__, **counts}), flush=True)
    os._exit(0)
torch.optim.Adam.step = first_step
from fxh_cli.train import main
sys.exit(main(sys.argv[1:]))
"""


def build(cache: str) -> str:
    """The prepared dataset in ``cache`` (built there first if missing)."""
    prepared = os.path.join(cache, "prepared")
    if os.path.exists(os.path.join(prepared, "manifest.json")):
        return prepared
    corpus = os.path.join(cache, "corpus")
    bindir = os.path.dirname(sys.executable)
    subprocess.run([os.path.join(bindir, "fxh-data"), "synth", corpus, "--subjects", str(SUBJECTS), "--sentences",
                    f"1-{SENTENCES}", "--seconds", str(SECONDS), "--no-gaps", "--quiet"], check=True)
    subprocess.run([os.path.join(bindir, "fxh-data"), "prepare", corpus, "-o", prepared, "--float16", "--quiet"],
                   check=True, stdout=subprocess.DEVNULL)
    return prepared


def start(python: str, prepared: str) -> dict:
    """One fresh ``fxh-train`` process of ``python`` until its first optimiser step: seconds,
    manifest parses, schema validations, the code it imported, its torch version."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        out = subprocess.run([python, "-c", CHILD, prepared, "-o", os.path.join(tmp, "run"), *TRAIN_ARGS],
                             check=True, capture_output=True, text=True, cwd=tmp,
                             env={**os.environ, "HF_HUB_OFFLINE": "1"}).stdout
    r = json.loads(out.strip().splitlines()[-1])
    return {**r, "seconds": r["first_step"] - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/fxh-bench-train-start"))
    ap.add_argument("--runs", type=int, default=3, help="starts per interpreter; the median is reported")
    ap.add_argument("--baseline", metavar="PYTHON", help="another tree's interpreter, its starts alternated with ours")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    prepared = build(args.cache)
    with open(os.path.join(prepared, "manifest.json")) as f:
        samples = len(json.load(f)["samples"])
    print(f"dataset: {prepared} ({samples} sequences); fxh-train DATASET -o RUN {' '.join(TRAIN_ARGS)}")
    pythons = {"baseline": args.baseline, "this": sys.executable} if args.baseline else {"this": sys.executable}
    runs: dict[str, list[dict]] = {name: [] for name in pythons}
    for _ in range(args.runs):
        for name, python in pythons.items():
            r = start(python, prepared)
            runs[name].append(r)
            print(f"  {name} ({r['code']}, torch {r['torch']}): start → first step {r['seconds']:.2f} s; "
                  f"manifest parses {r['parses']}, schema validations {r['validations']}", flush=True)
    median = {name: statistics.median(r["seconds"] for r in rs) for name, rs in runs.items()}
    for name, rs in runs.items():
        print(f"{name}: median {median[name]:.2f} s over {len(rs)} starts; manifest parses "
              f"{sorted({r['parses'] for r in rs})}, schema validations {sorted({r['validations'] for r in rs})}")
    if args.baseline:
        print(f"ratio this / baseline: {median['this'] / median['baseline']:.2f}")


if __name__ == "__main__":
    main()
