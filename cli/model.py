"""``fxh-train``, ``fxh-predict``, ``fxh-eval``: the FaceXHuBERT reference model on prepared shards."""

from __future__ import annotations

import argparse
import json
import os
import sys

from fxh_cli.options import Parser, int_in, positive_float
from fxh_cli.signals import Interrupted, raise_on_signals, report

MAX_BATCH = 4096  # samples per batch: more than any corpus' train split
MAX_STEPS = 100_000  # epochs, accumulation steps: bounded so an absurd value is a usage error, not an overflow

TRAIN_EPILOG = """\
examples:
  fxh-train prepared/ -o runs/fxh                       # hubert-base from the hub (or its cache), 100 epochs
  fxh-train prepared/ -o runs/fxh --encoder /models/hubert-base-ls960
  fxh-train prepared/ -o runs/tiny --encoder tiny --epochs 5   # random tiny encoder: a smoke test, not a model
  fxh-train prepared/ -o runs/fxh --resume              # continue exactly where it stopped
  fxh-train prepared/ -o runs/upstream --alignment upstream --audio-context full --epochs 101   # as the authors' code
"""
PREDICT_EPILOG = """\
examples:
  fxh-predict runs/fxh speech.wav -o out/speech.npy --subject F2 --emotion expressive
  fxh-predict runs/fxh speech.flac -o out/s.npy --subject F2 --condition M3 --frames obj
  fxh-predict FaceXHuBERT.pth speech.wav -o out/s.npy --dataset prepared/ --subject F1   # the released model
  fxh-predict runs/upstream speech.wav -o out/s.npy --checkpoint last --emotion expressive   # as the authors' predict
"""
EVAL_EPILOG = """\
examples:
  fxh-eval runs/fxh prepared/ --split test
  fxh-eval runs/fxh prepared/ --split test-B --preset codetalker --checkpoint last --json
  fxh-eval runs/fxh prepared/ --csv out/test.csv        # also one row per sequence and method
  fxh-eval --predictions out/faceformer out/codetalker prepared/ --units raw --preset codetalker --split test-A
"""


# the model's own errors, by module: those modules import torch, so they are looked up only once loaded
_MODEL_ERRORS = {"fxh_model.checkpoint": "CheckpointError", "fxh_model.encoder": "EncoderError",
                 "fxh_model.train": "TrainingDiverged"}


def _fail(prog: str, exc: Exception) -> int:
    from fxh_cli.data import os_error_line
    from fxh_data.io.names import safe_text

    print(f"{prog}: error: {safe_text(os_error_line(exc) if isinstance(exc, OSError) else str(exc))}", file=sys.stderr)
    return 1 if isinstance(exc, OSError) else 2


def _missing(prog: str, exc: ModuleNotFoundError) -> int:
    """One line naming the extra that brings a missing optional module; anything else goes on."""
    from fxh_data.extras import missing_extra

    line = missing_extra(exc, prefer="model")
    if line is None:
        raise exc
    print(f"{prog}: error: {line}", file=sys.stderr)
    return 2  # as for numba that cannot be imported (_fail)


def _user_errors() -> tuple[type[BaseException], ...]:
    """The exceptions said in one line. A model module that was never imported raised nothing:
    without torch (fxh-eval --predictions needs none) its errors are not looked up."""
    from fxh_data.errors import DatasetError, InputError

    model = tuple(getattr(sys.modules[name], error) for name, error in _MODEL_ERRORS.items() if name in sys.modules)
    return (InputError, DatasetError, *model, ValueError, KeyError, OSError)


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


def train_parser() -> Parser:
    from fxh_model.encoder import DEFAULT_ENCODER, FREEZE_PRESETS, TINY
    from fxh_model.modes import ALIGNED, ALIGNMENTS, AUDIO_CONTEXTS, FP32, FXH, PRECISIONS

    p = Parser(prog="fxh-train", epilog=TRAIN_EPILOG,
               description="Train FaceXHuBERT (HuBERT encoder + GRU decoder) on a prepared dataset's train split, "
                           "validating on its val split. Huber loss, Adam, batch 1 unless --batch-size; "
                           "under torchrun, DistributedDataParallel.")
    p.add_argument("dataset", metavar="DATASET",
                   help="a prepared dataset folder (checked first as fxh-data validate does, without hashing)")
    p.add_argument("-o", "--out", required=True, metavar="RUN_DIR",
                   help="a new or empty folder, or a run of fxh-train's (any other folder is refused)")
    p.add_argument("--encoder", default=DEFAULT_ENCODER, metavar=f"ID|DIR|{TINY}",
                   help=f"the HuBERT encoder: a hub id, a local folder in transformers format, or {TINY} (built in, "
                        "randomly initialised: a smoke test, not a model)")
    p.add_argument("--epochs", type=int_in(1, MAX_STEPS), default=100, metavar="N",
                   help="passes over the train split (default 100, the paper's; the authors' code runs 101 passes and "
                        "tests the last epoch's model: --epochs 101, then fxh-predict/fxh-eval --checkpoint last)")
    p.add_argument("--lr", type=positive_float, default=1e-4, metavar="RATE", help="Adam's learning rate")
    p.add_argument("--grad-accum", type=int_in(1, MAX_STEPS), default=1, metavar="N",
                   help="batches per optimiser step, each batch's loss divided by N")
    p.add_argument("--preset", default=None,
                   help="split preset: faceXhubert, codetalker or vocaset (default: the dataset's)")
    p.add_argument("--freeze", default="paper", choices=list(FREEZE_PRESETS), metavar="PRESET",
                   help="encoder parts without gradient (paper Table 3): none, conv, conv+projection, paper (those "
                        "and layers 0-1), layers:N (those and layers 0…N-1; N = 4, 6, 8, 10, 11), all")
    p.add_argument("--gru-layers", type=int_in(1, 64), default=2, metavar="N", help="GRU decoder layers")
    p.add_argument("--gru-hidden", type=int_in(1, 65536), default=256, metavar="UNITS",
                   help="GRU decoder hidden units per layer")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of every random generator training draws from (on CPU: same seed, same weights)")
    p.add_argument("--device", default="auto", help="auto (cuda, then mps, then cpu), or a torch device such as cuda:1")
    p.add_argument("--save-every", type=int_in(1, MAX_STEPS), default=1, metavar="EPOCHS",
                   help="write a checkpoint every EPOCHS epochs (and after the last)")
    p.add_argument("--resume", action="store_true",
                   help="continue RUN_DIR from its last checkpoint (after a kill, Ctrl-C or SIGTERM), "
                        "to the same final weights as an uninterrupted run")
    p.add_argument("--alignment", choices=ALIGNMENTS, default=FXH,
                   help="how encoder frames become output frames: fxh (the audio padded 40 samples at each end: "
                        "T frames' samples give exactly T frames) or upstream (the authors' code and released "
                        "weights: no padding, the odd encoder frame dropped). Stored in the run; fxh-predict and "
                        "fxh-eval use it")
    p.add_argument("--audio-context", choices=AUDIO_CONTEXTS, default=ALIGNED,
                   help="what the encoder hears: aligned (the scan's own floor(T·16000/fps) samples) or full (the "
                        "whole recording, as the authors' code encodes the whole _cut.wav; features cropped to T "
                        "frames). Stored in the run")
    p.add_argument("--batch-size", type=int_in(1, MAX_BATCH), default=1, metavar="N",
                   help="samples per optimiser step and process (default 1, the paper's): length-bucketed, padded, "
                        "each sample's loss and gradient those of batch 1; under torchrun the global batch is N × "
                        "processes")
    p.add_argument("--workers", type=int_in(0, 256), default=0, metavar="N",
                   help="DataLoader processes reading the shards (default 0: read in the training process)")
    p.add_argument("--precision", choices=PRECISIONS, default=FP32,
                   help="fp32 (default), or autocast to bf16 or fp16 (fp16 with a gradient scaler); stored in the run")
    p.add_argument("--compile", action="store_true",
                   help="torch.compile the GRU decoder (needs a C++ compiler; off by default: no gain measured on CPU)")
    p.add_argument("--json", action="store_true",
                   help="print the summary (per-epoch losses, checkpoints written) as one JSON object (no progress "
                        "bar)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def train_main(argv: list[str] | None = None) -> int:
    args = train_parser().parse_args(argv)
    raise_on_signals()
    try:
        from fxh_model.train import TrainOptions, train

        r = train(args.dataset, args.out, TrainOptions(
            encoder=args.encoder, epochs=args.epochs, lr=args.lr, grad_accum=args.grad_accum, seed=args.seed,
            device=args.device, preset=args.preset, freeze=args.freeze, gru_layers=args.gru_layers,
            gru_hidden=args.gru_hidden, save_every=args.save_every, resume=args.resume,
            progress=not (args.quiet or args.json), alignment=args.alignment, audio_context=args.audio_context,
            batch_size=args.batch_size, workers=args.workers, precision=args.precision, compile=args.compile))
        if r["rank"]:  # under torchrun rank 0 reports
            return 0
        checkpoints = _checkpoints(args.out)
    except ModuleNotFoundError as exc:
        return _missing("fxh-train", exc)
    except _user_errors() as exc:
        return _fail("fxh-train", exc)
    except Interrupted as exc:
        return report("fxh-train", exc, _resume_hint(args.out))
    if args.json:
        print(json.dumps({**r, "checkpoints": checkpoints}, indent=1))
        return 0
    last = r["metrics"][-1] if r["metrics"] else {}
    print(f"trained {args.out}: {r['epochs']} epochs on {r['train']} sequences ({len(r['subjects'])} subjects), "
          f"device {r['device']}; last train loss {last.get('train_loss', float('nan')):.4g}, "
          f"best val loss {'n/a' if r['best_val'] is None else format(r['best_val'], '.4g')}; "
          "metrics.csv, loss.png, checkpoints/")
    return 0


def _checkpoints(run: str) -> dict:
    """The checkpoint folders a run's pointers name: {"best": {"folder", "epoch"}, "last": …}."""
    from fxh_model.checkpoint import CHECKPOINTS, read_pointer
    from fxh_model.modes import POINTERS

    return {name: {"folder": os.path.join(run, CHECKPOINTS, record["folder"]), "epoch": record["epoch"]}
            for name in POINTERS if (record := read_pointer(run, name)) is not None}


def predict_parser() -> Parser:
    from fxh_model.modes import ALIGNMENTS, POINTERS

    p = Parser(prog="fxh-predict", epilog=PREDICT_EPILOG,
               description="Drive a trained model with a recording (wav/flac, any rate and length): "
                           "writes a (T, V, 3) float32 .npy in the corpus' raw units.")
    p.add_argument("checkpoint", metavar="MODEL",
                   help="run directory, a checkpoint folder or the .safetensors in one, or the authors' released .pth")
    p.add_argument("--checkpoint", dest="pointer", choices=POINTERS,
                   help="which checkpoint of a run directory: best (lowest validation loss) or last (the final "
                        "epoch's, the one the authors' code tests); default: best, else last")
    p.add_argument("audio", metavar="AUDIO", help="the recording: wav or flac, any sample rate, width and channels")
    p.add_argument("-o", "--out", required=True, metavar="OUT.npy",
                   help="the file to write (never the recording; an existing file only with --force)")
    p.add_argument("--force", action="store_true", help="replace an existing OUT.npy")
    p.add_argument("--subject", help="whose template (default: the first training subject)")
    p.add_argument("--condition", help="training subject whose style conditions the output (default: --subject "
                                       "when it was trained on, else the first training subject)")
    p.add_argument("--emotion", metavar="LABEL",
                   help="the emotion conditioning, one of the labels the model was trained with (BIWI: neutral, "
                        "expressive; the authors' predict script defaults to expressive); default neutral where "
                        "the model has it, else its first label")
    p.add_argument("--intensity", type=int, metavar="N",
                   help="the emotion's intensity, one of those the model was trained with (only for data with "
                        "intensities; default the lowest)")
    p.add_argument("--frames", choices=["obj", "ply"], help="also write one mesh per frame, in raw units, into "
                                                            "OUT_frames/ (a new or empty folder, or fxh's own)")
    p.add_argument("--dataset", metavar="DIR",
                   help="prepared dataset whose templates to use (needed for a released .pth); "
                        "refused unless it has the model's vertex count, frame rate and normalisation")
    p.add_argument("--alignment", choices=ALIGNMENTS,
                   help="how encoder frames become output frames (see fxh-train --help); default: the model's own, "
                        "the run's --alignment, upstream for a released .pth")
    p.add_argument("--device", default="auto", help="auto (cuda, then mps, then cpu), or a torch device such as cuda:1")
    p.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def predict_main(argv: list[str] | None = None) -> int:
    args = predict_parser().parse_args(argv)
    raise_on_signals()
    try:
        # never written over what it reads, even with --force: the recording, the run, the dataset
        from fxh_data.errors import DatasetError
        from fxh_data.io.outdir import check_new_file
        from fxh_model.checkpoint import resolve
        from fxh_model.evaluate import model_emotion
        from fxh_model.predict import predict_file
        from fxh_model.train import pick_device

        if not os.path.isfile(args.audio):
            raise DatasetError(f"{args.audio}: no such recording (a wav or flac file)")
        run = "" if args.checkpoint.endswith((".pth", ".pt")) else resolve(args.checkpoint, args.pointer)[1]
        check_new_file(args.out, args.force, inputs=(args.audio, args.checkpoint, run, args.dataset or ""))
        model, templates, stats, faces, weights = _predictor(args, pick_device(args.device))
        trained = model.cfg.subjects
        subject = args.subject or trained[0]
        if subject not in templates:
            raise ValueError(f"no template for subject {subject!r} (have {', '.join(templates)})")
        condition = args.condition or (subject if subject in trained else trained[0])
        if condition not in trained:
            raise ValueError(f"--condition {condition!r} is not a training subject ({', '.join(trained)})")
        emotion, intensity = _emotion(model.cfg, args)
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        r = predict_file(model, args.audio, args.out, templates[subject], stats[subject], trained.index(condition),
                         model_emotion(model.cfg, emotion, intensity, "--emotion/--intensity"), faces, args.frames,
                         intensity=intensity, progress=not (args.quiet or args.json))
    except ModuleNotFoundError as exc:
        return _missing("fxh-predict", exc)
    except _user_errors() as exc:
        return _fail("fxh-predict", exc)
    except Interrupted as exc:
        return report("fxh-predict", exc, "")
    if args.json:
        print(json.dumps({**r, "fps": model.cfg.output_fps, "subject": subject, "condition": condition,
                          "emotion": emotion, "intensity": intensity, "alignment": model.cfg.alignment,
                          "weights": weights}, indent=1))
        return 0
    source = (f"the authors' released weights {weights['path']}" if weights["released"] else
              f"checkpoint {weights['path']} (epoch {weights['epoch']})")
    print(f"predicted {r['npy']}: {r['frames']} frames ({r['seconds']:.2f} s at {model.cfg.output_fps:g} fps), "
          f"template {subject}, conditioned on {condition}, {emotion}"
          f"{'' if intensity is None else f' (intensity {intensity})'}; {source}, alignment {model.cfg.alignment}"
          + (f"; frames in {r['frames_dir']}" if "frames_dir" in r else ""))
    return 0


def _emotion(cfg, args: argparse.Namespace) -> tuple[str, int | None]:
    """The emotion label and intensity fxh-predict conditions on: the options, else the defaults."""
    from fxh_data.corpora import UNLABELLED_EMOTION

    emotion = args.emotion or (UNLABELLED_EMOTION if UNLABELLED_EMOTION in cfg.emotions else cfg.emotions[0])
    if args.intensity is not None and not cfg.intensities:
        raise ValueError(f"--intensity {args.intensity}: the model was trained on data without intensities")
    intensity = args.intensity if args.intensity is not None else (cfg.intensities[0] if cfg.intensities else None)
    return emotion, intensity


def _predictor(args: argparse.Namespace, device) -> tuple:
    """(model, templates, statistics, faces, weights) for fxh-predict: templates and statistics
    per subject from --dataset once it is checked to fit the model, else the run's own;
    ``weights`` says which: {"path", "released": the authors' .pth or a run's checkpoint,
    "epoch": the checkpoint's, None for a .pth}."""
    import numpy as np

    from fxh_data.normalize import SubjectStats
    from fxh_data.reader import PreparedDataset
    from fxh_model.checkpoint import (
        RELEASED_RECIPE,
        check_fits,
        dataset_terms,
        load_released,
        load_run,
        resolve,
        weights_metadata,
    )
    from fxh_model.modes import UPSTREAM

    if args.checkpoint.endswith((".pth", ".pt")):
        from fxh_data.corpora.biwi import SUBJECTS

        if args.pointer:
            raise ValueError(f"--checkpoint {args.pointer} picks a checkpoint of a run directory; "
                             f"{args.checkpoint} is a released .pth")
        if not args.dataset:
            raise ValueError("a released .pth carries no templates: give --dataset PREPARED_DIR")
        model = load_released(args.checkpoint, list(SUBJECTS), device, alignment=args.alignment or UPSTREAM)
        trained = {"vertices": model.cfg.n_vertices, "fps": model.cfg.output_fps, "recipe": RELEASED_RECIPE}
        weights = {"path": args.checkpoint, "released": True, "epoch": None}
    else:
        path, _ = resolve(args.checkpoint, args.pointer)
        model, config, run = load_run(path, device, alignment=args.alignment)
        trained = dataset_terms(config["dataset"])
        weights = {"path": path, "released": False, "epoch": weights_metadata(path).get("epoch", "unknown")}
    if args.dataset:
        ds = PreparedDataset(args.dataset)
        check_fits(trained, ds.manifest, args.checkpoint, args.dataset)
        return (model, {s: ds.template(s) for s in ds.subjects}, {s: ds.stats(s) for s in ds.subjects}, ds.faces,
                weights)
    with np.load(os.path.join(run, "templates.npz"), allow_pickle=False) as z:
        templates = {k.split(".")[0]: z[k] for k in z.files if k.endswith(".normalised")}
        faces = z["faces"]
    stats = {s: SubjectStats.from_json(d) for s, d in config["dataset"]["normalisation"]["subjects"].items()}
    return model, templates, stats, faces, weights


def eval_parser() -> Parser:
    from fxh_model.modes import POINTERS

    p = Parser(prog="fxh-eval", epilog=EVAL_EPILOG,
               usage="%(prog)s [options] CHECKPOINT DATASET\n       %(prog)s --predictions --units raw|normalised "
                     "[options] DIR [DIR ...] DATASET",
               description="MVE, LVE, FDD and FaceXHuBERT's mean face vertex error (distance to the ground-truth "
                           "surface) on a split, in normalised and raw units, beside the template and mean-offset "
                           "baselines: of a trained run's checkpoint, or of folders of any model's predictions.")
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="CHECKPOINT DATASET: a run directory (or a checkpoint folder in one) and a prepared dataset; "
                        "with --predictions: DIR [DIR ...] DATASET")
    p.add_argument("--split", default="test",
                   help="the split to score: train, val, test (faceXhubert, vocaset), test-A or test-B (codetalker)")
    p.add_argument("--preset", default=None,
                   help="split preset: faceXhubert, codetalker or vocaset (default: the dataset's)")
    p.add_argument("--checkpoint", dest="pointer", choices=POINTERS,
                   help="which checkpoint of a run directory: best (lowest validation loss) or last; default: best, "
                        "else last. The table and --json say which was used")
    p.add_argument("--predictions", action="store_true",
                   help="score folders of <key>.npy predictions of any model, one per key of the split, (T, V*3) or "
                        "(T, V, 3) on the dataset's topology and frame count; other .npy files are listed and ignored. "
                        "Each folder is a row of the table, named after it")
    p.add_argument("--units", choices=("raw", "normalised"),
                   help="with --predictions (required): the predictions' units, the corpus' raw ones or the dataset's "
                        "normalised ones")
    p.add_argument("--crop", action="store_true",
                   help="with --predictions: cut predictions longer than their ground truth to its length, as "
                        "CodeTalker's metric script does (default: any other frame count is refused)")
    p.add_argument("--no-surface", action="store_true",
                   help="skip the mean face vertex error (exact; ~6 ms per predicted frame of the BIWI face on two "
                        "cores, in each unit)")
    p.add_argument("--regions", metavar="DIR",
                   help="lve.txt and fdd.txt (lip and upper-face vertex indices) for a topology other than BIWI's, "
                        "e.g. FLAME's; without them LVE/FDD are computed on BIWI only")
    p.add_argument("--csv", metavar="PATH", help="also write one row per sequence and method: key, subject, frames, "
                                                 "method and every metric")
    p.add_argument("--force", action="store_true", help="replace an existing --csv file")
    p.add_argument("--json", action="store_true", help="print, instead of the table, the summary, the checkpoint or "
                                                       "folders scored and the per-sequence rows")
    p.add_argument("--device", default="auto", help="auto (cuda, then mps, then cpu), or a torch device such as cuda:1")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def eval_main(argv: list[str] | None = None) -> int:
    p = eval_parser()
    args = p.parse_args(argv)
    if args.predictions:
        if len(args.paths) < 2 or args.units is None or args.pointer:
            p.error("--predictions takes DIR [DIR ...] DATASET and --units raw|normalised, and no --checkpoint")
    elif len(args.paths) != 2 or args.units or args.crop:
        p.error("give CHECKPOINT DATASET (--units and --crop go with --predictions)")
    *sources, dataset = args.paths
    raise_on_signals()
    try:
        from fxh_data.assets import read_region
        from fxh_data.io.outdir import check_new_file
        from fxh_data.reader import PreparedDataset
        from fxh_model.evaluate import evaluate_checkpoint, score_predictions, write_csv

        if args.csv:
            check_new_file(args.csv, args.force, inputs=tuple(args.paths), option="--csv")
        regions = None if args.regions is None else tuple(read_region(os.path.join(args.regions, f"{n}.txt"))
                                                          for n in ("lve", "fdd"))
        ds = PreparedDataset(dataset)
        options = dict(surface=not args.no_surface, progress=not (args.quiet or args.json), regions=regions)
        if args.predictions:
            r = score_predictions(ds, args.split, args.preset, sources, args.units, args.crop, **options)
        else:
            r = evaluate_checkpoint(sources[0], ds, args.split, args.preset, args.pointer, args.device, **options)
        if args.csv:
            write_csv(args.csv, r)
    except ModuleNotFoundError as exc:
        return _missing("fxh-eval", exc)
    except (*_user_errors(), ImportError) as exc:  # ImportError: numba unusable (the surface metric), in one line
        return _fail("fxh-eval", exc)
    except Interrupted as exc:
        return report("fxh-eval", exc, "")
    for name, folder in r.get("predictions", {}).items():
        if folder["ignored"]:
            print(f"fxh-eval: note: {name}: ignored {len(folder['ignored'])} .npy files that are no key of "
                  f"{r['preset']}:{r['split']}: {', '.join(folder['ignored'])}", file=sys.stderr)
        if folder["cropped"]:
            print(f"fxh-eval: note: {name}: {folder['cropped']} predictions cut to their ground truth's length "
                  "(--crop)", file=sys.stderr)
    if args.json:
        print(json.dumps(r, indent=1))
        return 0
    print(_eval_table(r))
    return 0


def _eval_table(r: dict) -> str:
    """fxh-eval's table: what was scored and in which units, then a row per method."""
    cols = list(next(iter(r["results"].values())))
    if "checkpoint" in r:
        c = r["checkpoint"]
        named = "; " + " and ".join(c["pointers"]) if c["pointers"] else ""
        source = f"checkpoint {c['path']} (epoch {c['epoch']}{named})"
    else:
        source = "predictions: " + ", ".join(f"{n} ({f['path']}, {f['units']} units)"
                                             for n, f in r["predictions"].items())
    width = max(12, *(len(n) + 2 for n in r["results"]))
    lines = [source,
             f"{r['preset']}:{r['split']}: {r['sequences']} sequences, {r['frames']} frames; normalised units: "
             f"{r['normalisation']} ({r['normalised_units']}); raw: the corpus' units, BIWI mm, VOCASET m; "
             "LVE/FDD squared units" + ("" if r["regions"] else "; LVE/FDD not computed: no regions for this "
                                                                "topology, see --regions"),
             f"{'':<{width}}" + "".join(f"{k.removesuffix('_raw').upper() + (' raw' if k.endswith('_raw') else ''):>12}"
                                       for k in cols)]
    lines += [f"{name:<{width}}" + "".join(f"{res[k]:>12.4g}" for k in cols) for name, res in r["results"].items()]
    return "\n".join(lines)
