"""``fxh-data preview``: a sample and/or a prediction rendered to an MP4 with audio and a PNG
contact sheet."""

from __future__ import annotations

import argparse
import json

from fxh_cli.options import int_in

EPILOG = """\
examples:
  fxh-data preview prepared/ --key F2_41 -o F2_41.mp4
  fxh-data preview prepared/ --key F2_41 --npy pred_F2_41.npy -o compare.mp4
  fxh-data preview prepared/ --npy speech.npy --subject F2 --audio speech.wav -o speech.mp4"""
MAX_PANEL = 4096  # pixels


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from fxh_data.exports.preview import DEFAULT_PANEL, MIN_PANEL, SHEET_FRAMES

    pv = subparsers.add_parser("preview", help="render a sample and/or a prediction to an MP4 with audio and a PNG "
                                               "contact sheet (headless, CPU)",
                               description="Ground truth (--key), prediction (--npy) or both side by side with a "
                                           "per-vertex error colour map, with the sample's audio (or --audio), "
                                           "rendered offscreen with pyrender (EGL); H.264 + AAC by imageio-ffmpeg's "
                                           f"ffmpeg. The contact sheet (OUT.png) holds {SHEET_FRAMES} frames spread "
                                           "over the sequence.",
                               epilog=EPILOG)
    pv.add_argument("dataset", metavar="DIR", help="a prepared dataset folder")
    pv.add_argument("-o", "--out", required=True, metavar="OUT.mp4",
                    help="the video to write (.mp4 added if missing); the contact sheet goes to OUT.png")
    pv.add_argument("--key", help="the sample to show (its audio is used)")
    pv.add_argument("--npy", metavar="PRED.npy", help="a (T, V, 3) raw-unit prediction (fxh-predict's output)")
    pv.add_argument("--subject", help="whose template frames the camera (default: the sample's, else the first)")
    pv.add_argument("--audio", metavar="FILE", help="a wav/flac to mux instead of the sample's audio")
    pv.add_argument("--size", type=int_in(MIN_PANEL, MAX_PANEL), default=DEFAULT_PANEL, metavar="PIXELS",
                    help=f"width and height of one square panel in pixels, a multiple of 16, at least {MIN_PANEL}")
    pv.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    pv.add_argument("--force", action="store_true", help="replace an existing OUT.mp4 / OUT.png")
    pv.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fxh_data.exports.preview import preview

    p = preview(args.dataset, args.out, key=args.key, npy=args.npy, subject=args.subject, audio=args.audio,
                size=args.size, force=args.force, progress=not (args.quiet or args.json))
    r = p.written
    if args.json:
        print(json.dumps(r, indent=1))
        return 0
    err = f"; error colour scale 0–{r['error_max']:.3g} {p.unit}" if "error_max" in r else ""
    print(f"wrote {r['video']} ({r['frames']} frames at {r['fps']} fps, {r['seconds']:.2f} s, {r['size'][0]}x"
          f"{r['size'][1]}, {' | '.join(r['panels'])}, {'with' if r['audio'] else 'no'} audio{err}) and the contact "
          f"sheet {r['sheet']}")
    return 0
