"""``fxh-predict``: drive a trained model with a recording; a (T, V, 3) .npy in raw units (a weights or
parameters model: (T, C) and its channel names in ``<stem>.channels.json``)."""

from __future__ import annotations

import argparse
import dataclasses
import json

from fxh_cli.errors import run_command
from fxh_cli.options import Parser, float_in

LIVE_LINK_SUBJECT = "fxh"  # --live-link-subject's default
MAX_STREAM_S = 60.0  # --chunk-s, --lookahead-s: each encoder pass holds that much audio (offline's holds 24 s)

EPILOG = """\
examples:
  fxh-predict runs/fxh speech.wav -o out/speech.npy --subject F2 --emotion expressive
  fxh-predict runs/fxh speech.flac -o out/s.npy --subject F2 --condition M3 --frames obj
  fxh-predict FaceXHuBERT.pth speech.wav -o out/s.npy --dataset prepared/ --subject F1   # the released model
  fxh-predict runs/upstream speech.wav -o out/s.npy --checkpoint last --emotion expressive   # as the authors' predict
  fxh-predict runs/fxh long.wav -o out/long.npy --stream --chunk-s 0.5 --lookahead-s 0.5   # as a live stream
  fxh-predict runs/arkit speech.wav -o out/s.npy --stream --live-link 192.168.1.20:11111   # to Unreal's Live Link
  fxh-predict runs/fxh --export-onnx -o out/model.onnx   # the model as ONNX, its card beside it
  fxh-predict out/model.onnx speech.wav -o out/speech.npy --subject F2   # the same prediction on onnxruntime
"""


def build_parser() -> Parser:
    from fxh_model.inference.stream import CHUNK_S, CONTEXT_S, LOOKAHEAD_S
    from fxh_model.modes import ALIGNMENTS, POINTERS

    p = Parser(prog="fxh-predict", epilog=EPILOG,
               description="Drive a trained model with a recording (wav/flac, any rate and length): "
                           "writes a (T, V, 3) float32 .npy in the corpus' raw units; a model trained on weights or "
                           "parameters writes (T, C) float32 and the channel names beside it, OUT.channels.json.")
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
    p.add_argument("--live-link", metavar="HOST:PORT", type=_live_link_address,
                   help="with --stream: also send each frame's ARKit-52 weights, as it is predicted, to a Live Link "
                        "Face receiver over UDP (Unreal: a Live Link source 'Apple ARKit', port 11111), one packet "
                        "a frame at the frame rate: a weights model's own (matched by name), or for a vertex model "
                        "fitted to its frames with --rig")
    p.add_argument("--live-link-subject", metavar="NAME",
                   help=f"with --live-link: the Live Link subject name (default: {LIVE_LINK_SUBJECT})")
    p.add_argument("--rig", metavar="RIG",
                   help="with --live-link: a blendshape rig on the model's topology, in its raw units (a folder of "
                        "OBJs as ICT-FaceKit ships, a .gltf/.glb with morph targets, an Audio2Face-3D .npz) with "
                        "the 52 ARKit channels: each predicted frame's ARKit weights are fitted to it (bounded "
                        "least squares, weights in [0, 1], frame by frame)")
    p.add_argument("--live-link-unpaced", action="store_true",
                   help="with --live-link: send each frame as soon as it is predicted, not at the frame rate")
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
    if args.live_link and not args.stream:
        p.error("--live-link goes with --stream")
    if not args.live_link and (args.live_link_subject is not None or args.live_link_unpaced or args.rig):
        p.error("--live-link-subject, --live-link-unpaced and --rig go with --live-link")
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
    fitting = None
    if args.live_link:  # told before the model loads: a host that does not resolve, a rig that does not read
        from fxh_data.exports.livelink import resolve

        resolve(*args.live_link)
        fitting = _RigFit(args.rig) if args.rig else None
    predictor = Predictor.from_checkpoint(args.checkpoint, args.pointer, args.device, args.dataset, args.alignment)
    with _live_link_sender(args, predictor) as sender:
        if sender is not None:
            to_columns = _live_link_columns(args, predictor, fitting)
            stream["on_frames"] = lambda frames: sender.send(to_columns(frames))
        r = predictor.predict(args.audio, args.out, args.subject, args.condition, args.emotion, args.intensity,
                              args.frames, progress=not (args.quiet or args.json), stream=stream)
    if sender is not None:
        r["live_link"] = {**dataclasses.asdict(sender.result()), "rig": fitting.record() if fitting else None}
    if args.json:
        print(json.dumps(r, indent=1))
        return 0
    weights = r["weights"]
    source = (f"the authors' released weights {weights['path']}" if weights["released"] else
              f"checkpoint {weights['path']} (epoch {weights['epoch']})")
    strength = "" if r["intensity"] is None else f" (intensity {r['intensity']})"
    what = f"template {r['subject']}" if "motion" not in r else \
        f"{len(r['motion']['channels'])} {r['motion']['kind']} a frame (names in {r['channels_file']})"
    print(f"predicted {r['npy']}: {r['frames']} frames ({r['seconds']:.2f} s at {r['fps']:g} fps), "
          f"{what}, conditioned on {r['condition']}, {r['emotion']}{strength}; {source}, "
          f"alignment {r['alignment']}" + (f"; frames in {r['frames_dir']}" if "frames_dir" in r else "")
          + (f"; streamed: {r['stream']['chunk_s']:g} s chunks, {r['stream']['lookahead_s']:g} s look-ahead, "
             f"latency {r['stream']['latency_s']:g} s + compute" if "stream" in r else "")
          + (_live_link_line(r["live_link"]) if "live_link" in r else ""))
    return 0


def _live_link_address(text: str) -> tuple[str, int]:
    from fxh_data.errors import UsageError
    from fxh_data.exports.livelink import parse_address

    try:
        return parse_address(text)
    except UsageError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _live_link_sender(args, predictor):
    """``--live-link``'s sender at the model's frame rate (a context manager), else a null one (None)."""
    import contextlib

    from fxh_data.exports.livelink import LiveLinkSender

    if not args.live_link:
        return contextlib.nullcontext()
    host, port = args.live_link
    return LiveLinkSender(host, port, args.live_link_subject or LIVE_LINK_SUBJECT, predictor.model.cfg.output_fps,
                          realtime=not args.live_link_unpaced)


class _RigFit:
    """``--rig``: the rig's 52 ARKit channels (``Rig.ordered``: InputError naming the rig and a
    channel it lacks), fitted to each group of predicted frames; the worst and the mean residual
    so far (``fit.WeightsFit.residual``: RMS over vertices, raw units)."""

    def __init__(self, path: str) -> None:
        from fxh_data.motion.channels import ARKIT52
        from fxh_data.motion.rig import load_rig

        self.rig = load_rig(path).ordered(ARKIT52)
        self.frames, self.worst, self.total = 0, 0.0, 0.0

    def check(self, vertices: int, model: str) -> None:
        from fxh_data.errors import InputError

        if self.rig.vertices != vertices:
            raise InputError(self.rig.source, f"a rig of {self.rig.vertices} vertices, and the model {model} predicts "
                             f"{vertices}")

    def __call__(self, frames):
        """(n, V, 3) predicted frames → Live Link Face's (n, 61) columns of their fitted weights."""
        from fxh_data.exports.livelink import live_link_columns
        from fxh_data.motion.fit import fit_weights

        fit = fit_weights(self.rig, frames)
        self.frames += len(frames)
        self.worst, self.total = max(self.worst, float(fit.residual.max())), self.total + float(fit.residual.sum())
        return live_link_columns(fit.weights, self.rig.names, self.rig.source)

    def record(self) -> dict:
        return {"path": self.rig.source, "sha256": self.rig.sha256, "residual_max": self.worst,
                "residual_mean": self.total / self.frames if self.frames else 0.0}


def _live_link_columns(args, predictor, fitting: _RigFit | None):
    """How the model's frames become Live Link Face's 61 columns (``livelink.live_link_columns``):
    a weights model's own, matched by name (its channels must hold the 52 ARKit ones), or a vertex
    model's fitted with ``--rig``."""
    from fxh_data.errors import UsageError
    from fxh_data.exports.livelink import check_live_link_channels, live_link_columns
    from fxh_data.motion.representation import VERTICES, WEIGHTS

    motion = predictor.model.cfg.motion  # None: vertices
    kind = VERTICES if motion is None else motion["kind"]
    if kind != VERTICES and fitting is not None:
        raise UsageError(f"--rig fits weights to a vertex model's frames; {args.checkpoint} predicts {kind}")
    if kind == WEIGHTS:
        names, source = tuple(motion["channels"]), f"{args.checkpoint} (the model's channels)"
        check_live_link_channels(names, source)  # the ARKit channels, told now
        return lambda frames: live_link_columns(frames, names, source)
    if kind != VERTICES:
        raise UsageError(f"{args.checkpoint}: the model predicts {kind}, not ARKit-52 weights: nothing to send to "
                         "Live Link")
    if fitting is None:
        raise UsageError(f"{args.checkpoint}: the model predicts vertices, not ARKit-52 weights: give --rig RIG to "
                         "fit the weights to its frames")
    fitting.check(predictor.model.cfg.n_vertices, args.checkpoint)
    return fitting


def _live_link_line(sent: dict) -> str:
    pace = "at the frame rate" if sent["realtime"] else "unpaced"
    late = f", {sent['late']} late" if sent["late"] else ""
    rig = sent["rig"]
    fitted = (f"; weights fitted to {rig['path']}, residual RMS mean {rig['residual_mean']:.3g}, worst "
              f"{rig['residual_max']:.3g} (raw units)" if rig else "")
    return (f"; sent {sent['frames']} frames to Live Link {sent['host']}:{sent['port']} as subject "
            f"{sent['subject']} ({pace}{late}){fitted}")
