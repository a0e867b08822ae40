"""``fxh-data export``: a dataset in the layout other trainers read, or one sequence as a point
cache, mesh frames or a vertex animation texture."""

from __future__ import annotations

import argparse

from fxh_cli.options import print_result

EPILOG = """\
examples:
  fxh-data export prepared/ -o faceformer/ --naming codetalker
  fxh-data export prepared/ -o FaceXHuBERT/ --for faceXhubert    # FaceXHuBERT/BIWI/, templates_scaled.pkl
  fxh-data export prepared/ --format pc2 --key F2_41 -o F2_41.pc2
  fxh-data export prepared/ --format mdd --npy pred.npy --subject F2 -o pred.mdd
  fxh-data export prepared/ --format ply --key F2_41 -o F2_41_frames/
  fxh-data export prepared/ --format exr --key F2_41 -o F2_41_vat.exr"""
RESUME_HINT = "rerun the same command to finish"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from fxh_data.exports.trainers import (
        AUDIO_SPANS,
        DEFAULT_WAV_SUBTYPE,
        FACEFORMER,
        FORMATS,
        FULL,
        NAMINGS,
        TRAINERS,
        WAV_SUBTYPES,
    )

    ex = subparsers.add_parser("export", help="write a dataset in the layout other trainers read, or a sequence as a "
                                              "point cache (PC2/MDD) with its rest mesh",
                               description="faceformer: the wav/ + vertices_npy/ + templates.pkl layout that "
                                           "FaceFormer, CodeTalker, SelfTalk, FaceXHuBERT and FaceDiffuser load. "
                                           "pc2/mdd: one sequence (--key) or a prediction (--npy) in raw units, with "
                                           "the template as OBJ beside it.",
                               epilog=EPILOG)
    ex.add_argument("dataset", metavar="DIR", help="a prepared dataset folder")
    ex.add_argument("-o", "--out", required=True, metavar="OUT",
                    help="faceformer, obj, ply: a folder (new, empty or fxh's own); pc2, mdd, exr: the file to write "
                         "(.pc2, .mdd or .exr appended if missing; the rest mesh and companions beside it)")
    ex.add_argument("--format", default=FACEFORMER, choices=list(FORMATS),
                    help="faceformer: the trainers' layout of the whole dataset; the others one sequence: pc2/mdd "
                         "point cache, obj/ply one mesh per frame, exr vertex animation texture")
    ex.add_argument("--float32", action="store_true", help="exr: float pixels instead of half")
    ex.add_argument("--key", help="pc2/mdd/obj/ply: the sample to export")
    ex.add_argument("--npy", metavar="PRED.npy",
                    help="pc2/mdd/obj/ply: a (T, V, 3) raw-unit prediction (fxh-predict's output) instead")
    ex.add_argument("--subject", help="with --npy: whose template is the rest mesh")
    ex.add_argument("--naming", default=None, choices=list(NAMINGS),
                    help="faceformer: file names F1_41 (faceXhubert; the default), F2_e01 (codetalker: emotional "
                         "sequences only) or "
                         "FaceTalk_…_sentence01 (vocaset; the default for VOCASET data)")
    ex.add_argument("--for", dest="trainer", choices=list(TRAINERS), metavar="|".join(TRAINERS),
                    help="faceformer: write what that trainer's own code opens: its data folder inside OUT (BIWI/ or "
                         "vocaset/, the name its --dataset switch expects), its file names and template pickle "
                         "(FaceXHuBERT's templates_scaled.pkl)")
    ex.add_argument("--audio", choices=list(AUDIO_SPANS), default=FULL,
                    help="faceformer: the whole recording in each wav (full, the default: the trainers encode all of "
                         "it and crop the features) or only the span aligned with the frames (aligned: T frames own "
                         "floor(T*16000/fps) samples)")
    ex.add_argument("--wav-subtype", default=DEFAULT_WAV_SUBTYPE, choices=list(WAV_SUBTYPES),
                    help="faceformer: sample format of wav/: FLOAT is the shard's samples exactly; PCM_24/PCM_16 "
                         "(for tools that read only PCM, like Python's wave) round to 24/16 bits")
    ex.add_argument("--force", action="store_true", help="pc2/mdd/exr: replace existing output files")
    ex.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    ex.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fxh_data.exports.trainers import FACEFORMER, export_faceformer, export_sequence

    if args.format == FACEFORMER:
        r = export_faceformer(args.dataset, args.out, args.naming, progress=not (args.quiet or args.json),
                              wav_subtype=args.wav_subtype, audio=args.audio, trainer=args.trainer)
        print_result(args.json, {"format": args.format, **r}, _layout_line(r))
        return 0
    w = export_sequence(args.dataset, args.format, args.out, key=args.key, npy=args.npy, subject=args.subject,
                        force=args.force, half=not args.float32)
    print_result(args.json, w, _written_line(w))
    return 0


def _layout_line(r: dict) -> str:
    """``export_faceformer``'s record as the line fxh-data export prints."""
    left = r["left_out"]
    left = f"; {left['count']} {left['what']} left out ({r['naming']} names)" if left else ""
    clipped = f"; {r['clipped_samples']} audio samples clipped to full scale" if r["clipped_samples"] else ""
    audio = "whole recordings" if r["audio"] == "full" else "aligned audio"
    layout = f"{r['trainer']}'s layout in {r['folder']}" if r["trainer"] else "faceformer layout"
    return (f"exported {r['sequences']} sequences of {r['subjects']} subjects to {r['out']} ({layout}, {r['naming']} "
            f"names, {r['fps']} fps, {r['wav_subtype']} wavs, {audio}): wav/, vertices_npy/, {r['templates']}, "
            f"templates/, regions/{left}{clipped}")


def _written_line(w: dict) -> str:
    """``export_sequence``'s record as the line fxh-data export prints."""
    if "texture" in w:
        return (f"wrote {w['texture']} ({w['width']}x{w['height']} {w['pixel_type']}, {w['frames']} frames, "
                f"{w['rows_per_frame']} rows a frame, offsets in {w['units']}), {w['sidecar']} and the companion "
                f"mesh {w['mesh']} ({w['units']}; axes {w['axes']})")
    if "folder" in w:
        return f"wrote {w['frames']} .{w['format']} frames (raw units) to {w['folder']}"
    blender = w["blender"]
    return (f"wrote {w['cache']} ({w['frames']} frames at {w['fps']} fps, {w['points']} points, raw units) "
            f"and its rest mesh {w['rest_mesh']}; in Blender: import the OBJ with Forward Axis {blender['forward']}, "
            f"Up Axis {blender['up']}, add a Mesh Cache modifier with Frame Start {blender['frame_start']}, "
            f"set the scene to {w['fps']} fps")
