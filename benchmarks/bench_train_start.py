"""Benchmark: how long ``fxh-train`` takes from its start to its first optimiser step, and how
many times one start reads the manifest and checks it against the JSON schema.

A prepared dataset of about 1,000 short sequences (a synthetic BIWI corpus: 13 subjects × 77
sentences, ~0.12 s each, float16; built once into ``--cache``, reused after) is trained with the
built-in tiny encoder (``--encoder tiny``: no download) in a fresh process per run. That process
wraps ``fxh_data.dataset.manifest.parse_manifest`` (every manifest read goes through it) and
``jsonschema.Draft202012Validator.iter_errors`` (every schema check) to count them, and exits at
the first ``torch.optim.Adam.step``; the time is from just before the process is started to that
step (interpreter start and imports included). Each run's figures are printed with the machine;
run it with each tree's interpreter to compare two versions on one machine:

    python benchmarks/bench_train_start.py [--cache ~/.cache/fxh-bench-start] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
from bench_prepare import machine  # noqa: E402

SUBJECTS, SENTENCES, SECONDS = 13, 77, 0.12  # 1,001 sequences of 3 frames at 25 fps

CHILD = r"""
import json, os, sys, time
import jsonschema
import fxh_data.dataset.manifest as manifest
counts = {"parses": 0, "validations": 0}
parse, iter_errors = manifest.parse_manifest, jsonschema.Draft202012Validator.iter_errors
def counted_parse(*a, **k):
    counts["parses"] += 1
    return parse(*a, **k)
def counted_iter_errors(self, *a, **k):
    counts["validations"] += 1
    return iter_errors(self, *a, **k)
manifest.parse_manifest, jsonschema.Draft202012Validator.iter_errors = counted_parse, counted_iter_errors
import torch
def first_step(self, *a, **k):
    print(json.dumps({"first_step": time.time(), **counts}), flush=True)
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


def start(prepared: str) -> dict:
    """One fresh ``fxh-train`` process until its first optimiser step."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        out = subprocess.run([sys.executable, "-c", CHILD, prepared, "-o", os.path.join(tmp, "run"), "--encoder",
                              "tiny", "--epochs", "1", "--quiet", "--device", "cpu"],
                             check=True, capture_output=True, text=True,
                             env={**os.environ, "HF_HUB_OFFLINE": "1"}).stdout
    r = json.loads(out.strip().splitlines()[-1])
    return {"seconds": r["first_step"] - t0, "parses": r["parses"], "validations": r["validations"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/fxh-bench-train-start"))
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    print(f"machine: {machine()}")
    prepared = build(args.cache)
    with open(os.path.join(prepared, "manifest.json")) as f:
        samples = len(json.load(f)["samples"])
    import fxh_model

    print(f"code: {os.path.dirname(os.path.dirname(fxh_model.__file__))}; dataset: {prepared} ({samples} sequences)")
    runs = [start(prepared) for _ in range(args.runs)]
    for r in runs:
        print(f"  start → first step {r['seconds']:.2f} s; manifest parses {r['parses']}, "
              f"schema validations {r['validations']}")
    print(f"fastest: {min(r['seconds'] for r in runs):.2f} s")


if __name__ == "__main__":
    main()
