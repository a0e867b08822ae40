"""``fxh-predict``: drive a trained model with a recording; a (T, V, 3) .npy in raw units."""

from __future__ import annotations

import json

from fxh_cli.errors import run_command
from fxh_cli.options import Parser, float_in

MAX_STREAM_S = 60.0  # --chunk-s, --lookahead-s: each encoder pass holds that much audio (offline's holds 24 s)

EPILOG = """\
examples:
  fxh-predict runs/fxh speech.wav -o out/speech.npy --subject F2 --emotion expressive
  fxh-predict runs/fxh speech.flac -o out/s.npy --subject F2 --condition M3 --frames obj
  fxh-predict FaceXHuBERT.pth speech.wav -o out/s.npy --dataset prepared/ --subject F1   # the released model
  fxh-predict runs/upstream speech.wav -o out/s.npy --checkpoint last --emotion expressive   # as the authors' predict
  fxh-predict runs/fxh long.wav -o out/long.npy --stream --chunk-s 0.5 --lookahead-s 0.5   # as a live stream
  fxh-predict runs/fxh --export-onnx -o out/model.onnx   # the model as ONNX, its card beside it
  fxh-predict out/model.onnx speech.wav -o out/speech.npy --subject F2   # the same prediction on onnxruntime
"""


def build_parser() -> Parser:
    from fxh_model.inference.stream import CHUNK_S, CONTEXT_S, LOOKAHEAD_S
    from fxh_model.modes import ALIGNMENTS, POINTERS

    p = Parser(prog="fxh-predict", epilog=EPILOG,
               description="Drive a trained model with a recording (wav/flac, any rate and length): "
                           "writes a (T, V, 3) float32 .npy in the corpus' raw units.")
    p.add_argument("checkpoint", metavar="MODEL",
                   help="run directory, a checkpoint folder or the .safetensors in one, the authors' released .pth, "
                        "or a .onnx that --export-onnx wrote (its card beside it)")
    p.add_argument("--checkpoint", dest="pointer", choices=POINTERS,
                   help="which checkpoint of a run directory: best (lowest validation loss) or last (the final "
                        "epoch's, the one the authors' code tests); default: best, else last")
    p.add_argument("audio", metavar="AUDIO", nargs="?",
                   help="the recording: wav or flac, any sample rate, width and channels; with --stream also - (the "
                        "standard input) or a pipe, carrying wav (none with --export-onnx)")
    p.add_argument("-o", "--out", required=True, metavar="OUT.npy",
                   help="the file to write (never the recording; an existing file only with --force); with "
                        "--export-onnx the .onnx")
    p.add_argument("--export-onnx", action="store_true",
                   help="instead of predicting, write MODEL as an ONNX graph (the whole predictor: 16 kHz audio in, "
                        "frames out, dynamic length, this alignment, the conditioning as inputs) to OUT.onnx, with "
                        "OUT.card.json (its inputs, outputs, training and dataset) and OUT.templates.npz beside it")
    p.add_argument("--eval", metavar="EVAL.json", dest="evaluation",
                   help="with --export-onnx: an fxh-eval --json result to put in the model card")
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
    p.add_argument("--stream", action="store_true",
                   help="predict as from a live stream: the recording read a block at a time, encoded in chunks with "
                        f"a bounded look-ahead and {CONTEXT_S:g} s of left context, the GRU state carried, frames "
                        "appended to OUT.npy as they come (flat memory); the same frames as offline, within the "
                        "deviation that the shorter look-ahead and running audio statistics cause (README)")
    p.add_argument("--chunk-s", type=float_in(0, MAX_STREAM_S, lo_open=True), metavar="SECONDS",
                   help=f"with --stream: seconds of output frames per encoder pass (default: {CHUNK_S:g})")
    p.add_argument("--lookahead-s", type=float_in(0, MAX_STREAM_S), metavar="SECONDS",
                   help=f"with --stream: seconds of future audio the encoder hears past each chunk (default: "
                        f"{LOOKAHEAD_S:g}); a frame comes out at most chunk + look-ahead after its audio")
    p.add_argument("--device", default="auto", help="auto (cuda, then mps, then cpu), or a torch device such as cuda:1")
    p.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if not args.stream and (args.chunk_s is not None or args.lookahead_s is not None):
        p.error("--chunk-s and --lookahead-s go with --stream")
    if args.export_onnx:
        used = [o for o, v in (("AUDIO", args.audio), ("--stream", args.stream), ("--frames", args.frames),
                               ("--subject", args.subject), ("--condition", args.condition),
                               ("--emotion", args.emotion), ("--intensity", args.intensity)) if v]
        if used or not args.out.endswith(".onnx"):
            p.error(f"--export-onnx writes the model to OUT.onnx: {', '.join(used) or args.out} "
                    f"{'do' if len(used) > 1 else 'does'} not go with it")
        return run_command("fxh-predict", lambda: _export(args), prefer="onnx")
    if args.evaluation:
        p.error("--eval goes with --export-onnx")
    if args.audio is None:
        p.error("the following arguments are required: AUDIO")
    return run_command("fxh-predict", lambda: _predict(args), prefer="onnx" if args.checkpoint.endswith(".onnx")
                       else "model")


def _export(args) -> int:
    """Export as asked; print what was written."""
    from fxh_data.errors import UsageError
    from fxh_data.io.outdir import check_new_file
    from fxh_model.checkpoint import read_json
    from fxh_model.export.card import ONNX_SUFFIX, card_path, templates_path
    from fxh_model.export.onnx import export_onnx

    if args.checkpoint.endswith(ONNX_SUFFIX):
        raise UsageError(f"{args.checkpoint} is exported already: --export-onnx takes a run or a released .pth")
    for path in (args.out, card_path(args.out), templates_path(args.out)):
        check_new_file(path, args.force, inputs=(args.checkpoint, args.dataset or "", args.evaluation or ""))
    evaluation = read_json(args.evaluation, "fxh-eval --json result") if args.evaluation else None
    r = export_onnx(args.checkpoint, args.out, args.pointer, args.dataset, args.alignment, evaluation)
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        print(f"exported {r['onnx']} (ONNX opset {r['opset']}, sha256 {r['sha256'][:12]}…); card {r['card']}, "
              f"templates {r['templates']}")
    return 0


def _predict(args) -> int:
    """Predict as asked; print what was written."""
    from fxh_model.inference.predict import Predictor, check_request

    # never written over what it reads, even with --force: the recording, the run, the dataset
    check_request(args.checkpoint, args.audio, args.out, args.force, args.pointer, args.dataset, args.stream)
    stream = {"chunk_s": args.chunk_s, "lookahead_s": args.lookahead_s} if args.stream else None
    predictor = Predictor.from_checkpoint(args.checkpoint, args.pointer, args.device, args.dataset, args.alignment)
    r = predictor.predict(args.audio, args.out, args.subject, args.condition, args.emotion, args.intensity,
                          args.frames, progress=not (args.quiet or args.json), stream=stream)
    if args.json:
        print(json.dumps(r, indent=1))
        return 0
    weights = r["weights"]
    source = (f"the authors' released weights {weights['path']}" if weights["released"] else
              f"checkpoint {weights['path']} (epoch {weights['epoch']})")
    strength = "" if r["intensity"] is None else f" (intensity {r['intensity']})"
    print(f"predicted {r['npy']}: {r['frames']} frames ({r['seconds']:.2f} s at {r['fps']:g} fps), "
          f"template {r['subject']}, conditioned on {r['condition']}, {r['emotion']}{strength}; {source}, "
          f"alignment {r['alignment']}" + (f"; frames in {r['frames_dir']}" if "frames_dir" in r else "")
          + (f"; streamed: {r['stream']['chunk_s']:g} s chunks, {r['stream']['lookahead_s']:g} s look-ahead, "
             f"latency {r['stream']['latency_s']:g} s + compute" if "stream" in r else ""))
    return 0
