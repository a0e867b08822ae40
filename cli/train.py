"""``fxh-train``: train FaceXHuBERT on a prepared dataset's train split."""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import fields
from typing import TYPE_CHECKING

from fxh_cli.errors import run_command
from fxh_cli.options import Parser, add_timeout, float_in, int_in, positive_float

if TYPE_CHECKING:
    from fxh_model.training.options import TrainOptions

MAX_BATCH = 4096  # samples per batch: more than any corpus' train split
MAX_STEPS = 100_000  # epochs, accumulation steps: bounded so an absurd value is a usage error, not an overflow

EPILOG = """\
examples:
  fxh-train prepared/ -o runs/fxh                       # hubert-base from the hub (or its cache), 100 epochs
  fxh-train prepared/ -o runs/fxh --encoder /models/hubert-base-ls960
  fxh-train prepared/ -o runs/tiny --encoder tiny --epochs 5   # random tiny encoder: a smoke test, not a model
  fxh-train prepared/ -o runs/fxh --resume              # continue exactly where it stopped
  fxh-train prepared/ -o runs/upstream --alignment upstream --audio-context full --epochs 101   # as the authors' code
"""


def build_parser() -> Parser:
    from fxh_model.modes import ALIGNMENTS, AUDIO_CONTEXTS, PRECISIONS
    from fxh_model.network.encoder import FREEZE_PRESETS, TINY
    from fxh_model.training.options import TrainOptions

    p = Parser(prog="fxh-train", epilog=EPILOG,
               description="Train FaceXHuBERT (HuBERT encoder + GRU decoder) on a prepared dataset's train split, "
                           "validating on its val split. Huber loss, Adam, batch 1 unless --batch-size; "
                           "under torchrun, DistributedDataParallel.")
    p.add_argument("dataset", metavar="DATASET",
                   help="a prepared dataset folder (checked first as fxh-data validate does, without hashing), "
                        "or its http(s):// or s3:// URL (streamed once into a verified local cache)")
    p.add_argument("-o", "--out", required=True, metavar="RUN_DIR",
                   help="a new or empty folder, or a run of fxh-train's (any other folder is refused)")
    p.add_argument("--encoder", default=TrainOptions.encoder, metavar=f"ID|DIR|{TINY}",
                   help=f"the HuBERT encoder: a hub id, a local folder in transformers format, or {TINY} (built in, "
                        "randomly initialised: a smoke test, not a model)")
    p.add_argument("--epochs", type=int_in(1, MAX_STEPS), default=TrainOptions.epochs, metavar="N",
                   help="passes over the train split (default 100, the paper's; the authors' code runs 101 passes and "
                        "tests the last epoch's model: --epochs 101, then fxh-predict/fxh-eval --checkpoint last)")
    p.add_argument("--lr", type=positive_float, default=TrainOptions.lr, metavar="RATE", help="Adam's learning rate")
    p.add_argument("--grad-accum", type=int_in(1, MAX_STEPS), default=TrainOptions.grad_accum, metavar="N",
                   help="batches per optimiser step, each batch's loss divided by N")
    p.add_argument("--preset", default=TrainOptions.preset,
                   help="split preset: faceXhubert, codetalker or vocaset (default: the dataset's)")
    p.add_argument("--freeze", default=TrainOptions.freeze, choices=list(FREEZE_PRESETS), metavar="PRESET",
                   help="encoder parts without gradient (paper Table 3): none, conv, conv+projection, paper (those "
                        "and layers 0-1), layers:N (those and layers 0…N-1; N = 4, 6, 8, 10, 11), all")
    p.add_argument("--gru-layers", type=int_in(1, 64), default=TrainOptions.gru_layers, metavar="N",
                   help="GRU decoder layers")
    p.add_argument("--gru-hidden", type=int_in(1, 65536), default=TrainOptions.gru_hidden, metavar="UNITS",
                   help="GRU decoder hidden units per layer")
    p.add_argument("--seed", type=int, default=TrainOptions.seed,
                   help="seed of every random generator training draws from (on CPU: same seed, same weights)")
    p.add_argument("--device", default=TrainOptions.device,
                   help="auto (cuda, then mps, then cpu), or a torch device such as cuda:1")
    p.add_argument("--save-every", type=int_in(1, MAX_STEPS), default=TrainOptions.save_every, metavar="EPOCHS",
                   help="write a checkpoint every EPOCHS epochs (and after the last)")
    p.add_argument("--resume", action="store_true",
                   help="continue RUN_DIR from its last checkpoint (after a kill, Ctrl-C or SIGTERM), "
                        "to the same final weights as an uninterrupted run")
    p.add_argument("--alignment", choices=ALIGNMENTS, default=TrainOptions.alignment,
                   help="how encoder frames become output frames: fxh (the audio padded 40 samples at each end: "
                        "T frames' samples give exactly T frames) or upstream (the authors' code and released "
                        "weights: no padding, the odd encoder frame dropped). Stored in the run; fxh-predict and "
                        "fxh-eval use it")
    p.add_argument("--audio-context", choices=AUDIO_CONTEXTS, default=TrainOptions.audio_context,
                   help="what the encoder hears: aligned (the scan's own floor(T·16000/fps) samples) or full (the "
                        "whole recording, as the authors' code encodes the whole _cut.wav; features cropped to T "
                        "frames). Stored in the run")
    p.add_argument("--batch-size", type=int_in(1, MAX_BATCH), default=TrainOptions.batch_size, metavar="N",
                   help="samples per optimiser step and process (default 1, the paper's): length-bucketed, padded, "
                        "each sample's loss and gradient those of batch 1; under torchrun the global batch is N × "
                        "processes")
    p.add_argument("--workers", type=int_in(0, 256), default=TrainOptions.workers, metavar="N",
                   help="DataLoader processes reading the shards (default 0: read in the training process)")
    p.add_argument("--precision", choices=PRECISIONS, default=TrainOptions.precision,
                   help="fp32 (default), or autocast to bf16 or fp16 (fp16 with a gradient scaler); stored in the run")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the GRU decoder (needs a C++ compiler; off by default: no gain measured on CPU)")
    p.add_argument("--front-end-cache-gb", type=float_in(0, 1 << 20), default=TrainOptions.front_end_cache_gb,
                   metavar="GB",
                   help="memory (GiB) for the frozen conv front end's output, kept per utterance from the first epoch "
                        "on (exact; hubert-base: ~0.1 MB a second of audio); utterances past it are recomputed each "
                        "epoch (default 4; 0: none)")
    p.add_argument("--rig", metavar="RIG",
                   help="a weights dataset's blendshape rig (a folder of OBJs named by channel, a .gltf/.glb with "
                        "morph targets, an Audio2Face-3D .npz): each epoch's validation also scores the motion decoded "
                        "through it (val_mve, and val_lve with --regions) in metrics.jsonl; changes no weight")
    p.add_argument("--regions", metavar="DIR",
                   help="with --rig: lve.txt (and fdd.txt) indexing the rig's topology, for the validation LVE")
    p.add_argument("--json", action="store_true",
                   help="print the summary (per-epoch losses, checkpoints written) as one JSON object (no progress "
                        "bar)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_timeout(p)
    return p


def train_options(args: argparse.Namespace) -> TrainOptions:
    """The parsed command line as ``TrainOptions``: each option whose dest is a field's name."""
    from fxh_model.training.options import TrainOptions

    given = vars(args)
    return TrainOptions(**{f.name: given[f.name] for f in fields(TrainOptions) if f.name in given},
                        progress=not (args.quiet or args.json))


def _rig(args: argparse.Namespace) -> tuple:
    """(rig, regions) of --rig and --regions, each None where not given."""
    rig = regions = None
    if args.rig is not None:
        from fxh_data.motion.rig import load_rig

        rig = load_rig(args.rig)
    if args.regions is not None:
        from fxh_model.evaluation.evaluate import read_regions

        regions = read_regions(args.regions)
    return rig, regions


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.timeout is not None:  # for the URL's download (fxh_data.dataset.remote), as its environment variable would
        from fxh_data.dataset.remote import TIMEOUT_ENV

        os.environ[TIMEOUT_ENV] = str(args.timeout)
    def body() -> int:
        from fxh_model.checkpoint import pointed
        from fxh_model.training.trainer import train

        r = train(args.dataset, args.out, train_options(args), *_rig(args))
        if r["rank"]:  # under torchrun rank 0 reports
            return 0
        checkpoints = pointed(args.out)
        if args.json:
            print(json.dumps({**r, "checkpoints": checkpoints}, indent=1))
            return 0
        last = r["metrics"][-1] if r["metrics"] else {}
        motion = f", {r['motion']}" if "motion" in r else ""
        mae = f", last val mean absolute error {last['val_mae']:.4g}" if "val_mae" in last else ""
        mae += "".join(f", val {k.upper()} through the rig {last['val_' + k]:.4g}" for k in ("mve", "lve")
                       if "val_" + k in last)
        print(f"trained {args.out}: {r['epochs']} epochs on {r['train']} sequences ({len(r['subjects'])} subjects"
              f"{motion}), device {r['device']}; last train loss {last.get('train_loss', float('nan')):.4g}, "
              f"best val loss {'n/a' if r['best_val'] is None else format(r['best_val'], '.4g')}{mae}; "
              "metrics.csv, loss.png, checkpoints/")
        return 0

    return run_command("fxh-train", body, prefer="model", resume_hint=lambda: _resume_hint(args.out))


def _resume_hint(run: str) -> str:
    """After an interruption: what rerunning gives, from the last checkpoint on disk."""
    from fxh_model.checkpoint import LAST, CheckpointError, read_pointer

    try:
        last = read_pointer(run, LAST)
    except CheckpointError:
        last = None
    if last is None:
        return "no checkpoint was written: rerun the same command to start again"
    return f"rerun with --resume to continue from the checkpoint of epoch {last['epoch']}"

