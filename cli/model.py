"""``fxh-train``, ``fxh-predict``, ``fxh-eval``: the FaceXHuBERT reference model on prepared shards."""

from __future__ import annotations

import argparse
import json
import os
import sys

from fxh_cli.options import Parser, positive_float, positive_int
from fxh_cli.signals import Interrupted, raise_on_signals, report

TRAIN_EPILOG = """\
examples:
  fxh-train prepared/ -o runs/fxh                       # hubert-base from the hub (or its cache), 100 epochs
  fxh-train prepared/ -o runs/fxh --encoder /models/hubert-base-ls960
  fxh-train prepared/ -o runs/tiny --encoder tiny --epochs 5   # random tiny encoder: a smoke test, not a model
  fxh-train prepared/ -o runs/fxh --resume              # continue exactly where it stopped
"""
PREDICT_EPILOG = """\
examples:
  fxh-predict runs/fxh speech.wav -o out/speech.npy --subject F2 --emotion expressive
  fxh-predict runs/fxh speech.flac -o out/s.npy --subject F2 --condition M3 --frames obj
  fxh-predict FaceXHuBERT.pth speech.wav -o out/s.npy --dataset prepared/ --subject F1   # the released model
"""
EVAL_EPILOG = """\
examples:
  fxh-eval runs/fxh prepared/ --split test
  fxh-eval runs/fxh prepared/ --split test-B --preset codetalker --json
"""


def _fail(prog: str, exc: Exception) -> int:
    from fxh_cli.data import os_error_line
    from fxh_data.io.names import safe_text

    print(f"{prog}: error: {safe_text(os_error_line(exc) if isinstance(exc, OSError) else str(exc))}", file=sys.stderr)
    return 1 if isinstance(exc, OSError) else 2


def _user_errors():
    from fxh_data.errors import DatasetError, InputError
    from fxh_model.checkpoint import CheckpointError
    from fxh_model.encoder import EncoderError
    from fxh_model.train import TrainingDiverged

    return (InputError, DatasetError, CheckpointError, EncoderError, TrainingDiverged, ValueError, KeyError, OSError)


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


def train_main(argv: list[str] | None = None) -> int:
    p = Parser(prog="fxh-train", epilog=TRAIN_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
               description="Train FaceXHuBERT (HuBERT encoder + GRU decoder) on a prepared dataset's train split, "
                           "validating on its val split. Huber loss, Adam, batch 1.")
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("-o", "--out", required=True, metavar="RUN_DIR",
                   help="a new or empty folder, or a run of fxh-train's (any other folder is refused)")
    p.add_argument("--encoder", default="facebook/hubert-base-ls960", metavar="ID_OR_DIR|tiny")
    p.add_argument("--epochs", type=positive_int, default=100)
    p.add_argument("--lr", type=positive_float, default=1e-4)
    p.add_argument("--grad-accum", type=positive_int, default=1, metavar="N",
                   help="steps of batch 1 per optimiser update")
    p.add_argument("--preset", default=None, help="split preset (default: the dataset's)")
    p.add_argument("--freeze", default="paper", help="none, conv, conv+projection, paper, layers:N, all")
    p.add_argument("--gru-layers", type=positive_int, default=2)
    p.add_argument("--gru-hidden", type=positive_int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", help="auto (cuda, mps, cpu), or a torch device")
    p.add_argument("--save-every", type=positive_int, default=1, metavar="EPOCHS")
    p.add_argument("--resume", action="store_true",
                   help="continue RUN_DIR from its last checkpoint (after a kill, Ctrl-C or SIGTERM), "
                        "to the same final weights as an uninterrupted run")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    raise_on_signals()
    try:
        from fxh_model.train import TrainOptions, train

        r = train(args.dataset, args.out, TrainOptions(
            encoder=args.encoder, epochs=args.epochs, lr=args.lr, grad_accum=args.grad_accum, seed=args.seed,
            device=args.device, preset=args.preset, freeze=args.freeze, gru_layers=args.gru_layers,
            gru_hidden=args.gru_hidden, save_every=args.save_every, resume=args.resume, progress=not args.quiet))
    except _user_errors() as exc:
        return _fail("fxh-train", exc)
    except Interrupted as exc:
        return report("fxh-train", exc, _resume_hint(args.out))
    last = r["metrics"][-1] if r["metrics"] else {}
    print(f"trained {args.out}: {r['epochs']} epochs on {r['train']} sequences ({len(r['subjects'])} subjects), "
          f"device {r['device']}; last train loss {last.get('train_loss', float('nan')):.4g}, "
          f"best val loss {'n/a' if r['best_val'] is None else format(r['best_val'], '.4g')}; "
          "metrics.csv, loss.png, checkpoints/")
    return 0


def predict_main(argv: list[str] | None = None) -> int:
    p = Parser(prog="fxh-predict", epilog=PREDICT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
               description="Drive a trained model with a recording (wav/flac, any rate and length): "
                           "writes a (T, V, 3) float32 .npy in the corpus' raw units.")
    p.add_argument("checkpoint", metavar="CHECKPOINT", help="run directory, .safetensors in one, or a released .pth")
    p.add_argument("audio", metavar="AUDIO")
    p.add_argument("-o", "--out", required=True, metavar="OUT.npy",
                   help="the file to write (never the recording; an existing file only with --force)")
    p.add_argument("--force", action="store_true", help="replace an existing OUT.npy")
    p.add_argument("--subject", help="whose template (default: the first training subject)")
    p.add_argument("--condition", help="training subject whose style conditions the output (default: --subject "
                                       "when it was trained on, else the first training subject)")
    p.add_argument("--emotion", choices=["neutral", "expressive"], default="neutral")
    p.add_argument("--frames", choices=["obj", "ply"], help="also write one mesh per frame into OUT_frames/ "
                                                            "(a new or empty folder, or fxh's own)")
    p.add_argument("--dataset", help="prepared dataset whose templates to use (needed for a released .pth); "
                                     "refused unless it has the model's vertex count, frame rate and normalisation")
    p.add_argument("--device", default="auto")
    args = p.parse_args(argv)
    raise_on_signals()
    try:
        from fxh_data.io.outdir import check_new_file
        from fxh_model.predict import predict_file
        from fxh_model.train import pick_device

        check_new_file(args.out, args.force, inputs=(args.audio, args.checkpoint))
        model, templates, stats, faces = _predictor(args, pick_device(args.device))
        trained = model.cfg.subjects
        subject = args.subject or trained[0]
        if subject not in templates:
            raise ValueError(f"no template for subject {subject!r} (have {', '.join(templates)})")
        condition = args.condition or (subject if subject in trained else trained[0])
        if condition not in trained:
            raise ValueError(f"--condition {condition!r} is not a training subject ({', '.join(trained)})")
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        r = predict_file(model, args.audio, args.out, templates[subject], stats[subject], trained.index(condition),
                         1 if args.emotion == "expressive" else 0, faces, args.frames)
    except _user_errors() as exc:
        return _fail("fxh-predict", exc)
    except Interrupted as exc:
        return report("fxh-predict", exc, "")
    print(f"predicted {r['npy']}: {r['frames']} frames ({r['seconds']:.2f} s at {model.cfg.output_fps:g} fps), "
          f"template {subject}, conditioned on {condition}, {args.emotion}"
          + (f"; frames in {r['frames_dir']}" if "frames_dir" in r else ""))
    return 0


def _predictor(args: argparse.Namespace, device) -> tuple:
    """(model, templates, statistics, faces) for fxh-predict: templates and statistics per subject
    from --dataset once it is checked to fit the model, else the run's own."""
    import numpy as np

    from fxh_data.normalize import SubjectStats
    from fxh_data.reader import PreparedDataset
    from fxh_model.checkpoint import RELEASED_RECIPE, check_fits, dataset_terms, load_released, load_run

    if args.checkpoint.endswith((".pth", ".pt")):
        from fxh_data.corpora.biwi import SUBJECTS

        if not args.dataset:
            raise ValueError("a released .pth carries no templates: give --dataset PREPARED_DIR")
        model = load_released(args.checkpoint, list(SUBJECTS), device)
        trained = {"vertices": model.cfg.n_vertices, "fps": model.cfg.output_fps, "recipe": RELEASED_RECIPE}
    else:
        model, config, run = load_run(args.checkpoint, device)
        trained = dataset_terms(config["dataset"])
    if args.dataset:
        ds = PreparedDataset(args.dataset)
        check_fits(trained, ds.manifest, args.checkpoint, args.dataset)
        return model, {s: ds.template(s) for s in ds.subjects}, {s: ds.stats(s) for s in ds.subjects}, ds.faces
    with np.load(os.path.join(run, "templates.npz"), allow_pickle=False) as z:
        templates = {k.split(".")[0]: z[k] for k in z.files if k.endswith(".normalised")}
        faces = z["faces"]
    stats = {s: SubjectStats.from_json(d) for s, d in config["dataset"]["normalisation"]["subjects"].items()}
    return model, templates, stats, faces


def eval_main(argv: list[str] | None = None) -> int:
    p = Parser(prog="fxh-eval", epilog=EVAL_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
               description="MVE, LVE, FDD and FaceXHuBERT's mean face vertex error (surface distance, "
                           "pymeshlab) on a split, beside the template and mean-offset baselines.")
    p.add_argument("checkpoint", metavar="CHECKPOINT")
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("--split", default="test")
    p.add_argument("--preset", default=None)
    p.add_argument("--no-surface", action="store_true", help="skip the (slow) pymeshlab surface distance")
    p.add_argument("--regions", metavar="DIR",
                   help="lve.txt and fdd.txt (lip and upper-face vertex indices) for a topology other than BIWI's, "
                        "e.g. FLAME's; without them LVE/FDD are computed on BIWI only")
    p.add_argument("--json", action="store_true")
    p.add_argument("--device", default="auto")
    args = p.parse_args(argv)
    raise_on_signals()
    try:
        from fxh_data.assets import read_region
        from fxh_data.reader import PreparedDataset
        from fxh_model.checkpoint import check_fits, dataset_terms, load_run
        from fxh_model.evaluate import evaluate
        from fxh_model.train import pick_device

        regions = None if args.regions is None else tuple(read_region(os.path.join(args.regions, f"{n}.txt"))
                                                          for n in ("lve", "fdd"))
        model, config, _ = load_run(args.checkpoint, pick_device(args.device))
        ds = PreparedDataset(args.dataset)
        check_fits(dataset_terms(config["dataset"]), ds.manifest, args.checkpoint, args.dataset)
        r = evaluate(model, ds, args.split, args.preset, surface=not args.no_surface, progress=not args.json,
                     regions=regions)
    except _user_errors() as exc:
        return _fail("fxh-eval", exc)
    except Interrupted as exc:
        return report("fxh-eval", exc, "")
    if args.json:
        print(json.dumps(r, indent=1))
        return 0
    cols = [("mve", "MVE"), ("mve_raw", "MVE raw"), ("lve", "LVE"), ("lve_raw", "LVE raw"), ("fdd", "FDD"),
            ("fdd_raw", "FDD raw"), ("mfve_raw", "MFVE raw")]
    cols = [(k, h) for k, h in cols if k in r["results"]["model"]]
    print(f"{r['preset']}:{r['split']}: {r['sequences']} sequences, {r['frames']} frames "
          "(raw: the corpus' units, BIWI mm, VOCASET m; LVE/FDD squared units"
          f"{'' if r['regions'] else '; LVE/FDD not computed: no regions for this topology, see --regions'})")
    print(f"{'':<12}" + "".join(f"{h:>12}" for _, h in cols))
    for name, res in r["results"].items():
        print(f"{name:<12}" + "".join(f"{res[k]:>12.4g}" for k, _ in cols))
    return 0
