"""``fxh-data export``: a dataset in the layout other trainers read, or one sequence as a point
cache, mesh frames or a vertex animation texture."""

from __future__ import annotations

import argparse
import dataclasses

from fxh_cli.options import print_result

EPILOG = """\
examples:
  fxh-data export prepared/ -o faceformer/ --naming codetalker
  fxh-data export prepared/ -o FaceXHuBERT/ --for faceXhubert    # FaceXHuBERT/BIWI/, templates_scaled.pkl
  fxh-data export prepared/ --format pc2 --key F2_41 -o F2_41.pc2
  fxh-data export prepared/ --format mdd --npy pred.npy --subject F2 -o pred.mdd
  fxh-data export prepared/ --format ply --key F2_41 -o F2_41_frames/
  fxh-data export prepared/ --format exr --key F2_41 -o F2_41_vat.exr
  fxh-data export prepared/ --format usd --npy pred.npy --subject F2 -o pred.usd
  fxh-data export prepared/ --format glb --key F2_41 -o F2_41.glb    # morph targets, the error reported
  fxh-data export arkit/ --format livelink --key F2_41 -o F2_41.csv    # weights: a Live Link Face take"""
RESUME_HINT = "rerun the same command to finish"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from fxh_data.exports.formats import EXPORTS, FILE, FOLDER
    from fxh_data.exports.trainers import (
        AUDIO_SPANS,
        DEFAULT_WAV_SUBTYPE,
        FACEFORMER,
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
                    help=_out_help(EXPORTS, FOLDER, FILE))
    ex.add_argument("--format", default=FACEFORMER, choices=list(EXPORTS), help=_format_help(EXPORTS))
    ex.add_argument("--float32", action="store_true", help="exr: float pixels instead of half")
    ex.add_argument("--targets", type=int, metavar="K",
                    help="glb: K morph targets for a vertex sequence's basis (default: the fewest within 0.04%% of "
                         "the mesh's size, 0.1 mm on a face; the error is reported)")
    ex.add_argument("--rig", metavar="RIG",
                    help="usd/glb of a weights dataset: the blendshape rig its channels drive (an ICT-FaceKit OBJ "
                         "folder, a .gltf/.glb with morph targets or an Audio2Face-3D .npz), written as blend shapes")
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
    ex.add_argument("--force", action="store_true",
                    help=f"{'/'.join(_named(EXPORTS, FILE))}: replace existing output files")
    ex.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    ex.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fxh_data.exports.formats import EXPORTS, ExportRequest, export

    request = ExportRequest(args.dataset, args.out, key=args.key, npy=args.npy, subject=args.subject, force=args.force,
                            half=not args.float32, targets=args.targets, rig=args.rig, naming=args.naming,
                            trainer=args.trainer, audio=args.audio, wav_subtype=args.wav_subtype,
                            progress=not (args.quiet or args.json))
    written = export(request, args.format)
    print_result(args.json, dataclasses.asdict(written), EXPORTS[args.format].line(written))
    return 0


def _or(words: list[str]) -> str:
    """["a", "b", "c"] → "a, b or c"."""
    return " or ".join(filter(None, (", ".join(words[:-1]), words[-1])))


def _format_help(formats: dict) -> str:
    """--format's help from ``EXPORTS``: the whole-dataset formats, then the others by summary."""
    by_summary: dict[str, list[str]] = {}
    for f in formats.values():
        if not f.whole_dataset:
            by_summary.setdefault(f.summary, []).append(f.name)
    whole = "; ".join(f"{f.name}: {f.summary}" for f in formats.values() if f.whole_dataset)
    return f"{whole}; the others one sequence: " + ", ".join(f"{'/'.join(n)} {s}" for s, n in by_summary.items())


def _named(formats: dict, output: str) -> list[str]:
    """The names of the formats whose -o is ``output`` (a folder or a file)."""
    return [f.name for f in formats.values() if f.output == output]


def _out_help(formats: dict, folder: str, file: str) -> str:
    """-o's help from ``EXPORTS``: which formats write into a folder, which write a file."""
    files = _named(formats, file)
    suffixes = list(dict.fromkeys(f".{formats[n].extension}" for n in files))  # each once (livelink writes .csv)
    return (f"{', '.join(_named(formats, folder))}: a folder (new, empty or fxh's own); {', '.join(files)}: the file "
            f"to write ({_or(suffixes)} appended if missing; the rest mesh and companions beside it)")
