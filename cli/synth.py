"""``fxh-data synth``: a synthetic corpus in BIWI's format (or VOCASET's, the trainers' layout, a
MEAD-style table, ARKit-52 weights as Live Link Face takes or a table, ARTalk's FLAME layout), a
synthetic ARKit-52 rig or FLAME-format model, clearly labelled synthetic; or the bundled real
speech recording."""

from __future__ import annotations

import argparse

from fxh_cli.options import float_in, print_result
from fxh_data.errors import UsageError

EPILOG = """\
examples:
  fxh-data synth corpus/ --subjects 4 --sentences 1-3,37-40,41-43,77-80 --seconds 2
  fxh-data synth big/ --subjects 14 --sentences 1-80 --seconds 6.5   # full BIWI scale (~6.5 s a sequence)
  fxh-data synth VOCASET --layout vocaset --subjects 12 --sentences 1-2   # VOCASET as distributed
  fxh-data synth FaceFormer/vocaset --layout faceformer --subjects 2       # the trainers' layout, 60 fps
  fxh-data synth MEAD --layout table --subjects 2 --seconds 0.4            # LIST.csv and OBJ frame folders
  fxh-data synth demo --layout speech                                      # demo/speech.wav, a real recording
  fxh-data synth takes --layout livelink --subjects 2 --sentences 1-3      # Live Link Face take folders
  fxh-data synth arkit --layout arkit-table                                # LIST.csv of (T, 52) .npy weights
  fxh-data synth ARTalk --layout artalk                                    # metadata.json, audios/, motions/
  fxh-data synth rig --layout arkit-rig                                    # an ARKit-52 rig, a folder of OBJs
  fxh-data synth flame --layout flame-model                                # a FLAME-format model (synthetic)
"""
SENTENCES = range(1, 81)  # BIWI's sentence ids; 41–80 are the emotional e01–e40
MAX_SECONDS = 60


def _ranges(text: str, ids: range = SENTENCES) -> tuple[int, ...]:
    """Sentence ids such as '1-3,41-43': each within ``ids`` (BIWI's 1–80)."""
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-", 1)
                if int(b) < int(a):
                    raise argparse.ArgumentTypeError(f"{text!r}: the range {part} runs backwards; write {b}-{a}")
                out.extend(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a list of ids and ranges such as 1-3,41-43") from None
    if not out or not all(i in ids for i in out):
        where = "1–80 (41–80 are e01–e40)" if ids == SENTENCES else f"{ids.start}–{ids.stop - 1}"
        raise argparse.ArgumentTypeError(f"{text!r}: sentence ids are {where}")
    return tuple(out)


def _subjects(text: str) -> tuple[str, ...]:
    from fxh_data.corpora.biwi import SUBJECTS

    if text.isdigit():
        n = int(text)
        if not 1 <= n <= len(SUBJECTS):
            raise argparse.ArgumentTypeError(f"between 1 and {len(SUBJECTS)} subjects")
        return SUBJECTS[:n]
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [s for s in names if s not in SUBJECTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown BIWI subject(s) {', '.join(unknown) or text!r}: "
                                         f"choose from {', '.join(SUBJECTS)}")
    return names


def _checked(parse):
    """An argparse type that checks ``text`` with ``parse`` when the command line is read (so a bad
    value writes nothing) and keeps the text: what it means depends on ``--layout``."""
    def check(text: str) -> str:
        parse(text)
        return text
    return check


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from fxh_data.prepare.synth import LAYOUTS, SynthOptions

    sy = subparsers.add_parser("synth", help="write a synthetic corpus (clearly labelled synthetic) in BIWI's or "
                                             "another layout, or the bundled speech recording",
                               epilog=EPILOG,
                               description="biwi (the default): archives in BIWI's distributed layout built on the "
                                           "real BIWI topology, with lip motion driven by a real speech recording. "
                                           "vocaset: data_verts.npy and its pickles as VOCASET is distributed (60 fps, "
                                           "a 5023-vertex stand-in for FLAME). faceformer: the trainers' wav/ + "
                                           "vertices_npy/ + templates.pkl layout of that VOCASET (60 fps). table: a "
                                           "MEAD-style LIST.csv with per-frame OBJ folders numbered as Blender writes "
                                           "them. livelink: Live Link Face take folders (CSV and .wav), ARKit-52 "
                                           "weights following the speech. arkit-table: a LIST.csv of (T, 52) .npy "
                                           "weights with channels files, one take in another column order. artalk: "
                                           "ARTalk's metadata.json, audios/ (16 kHz), motions/ (T, 106) FLAME "
                                           "parameters. arkit-rig: an ARKit-52 blendshape rig as ICT-FaceKit's "
                                           "folder of OBJs, for fxh-data decode --rig. flame-model: a FLAME-format "
                                           "model pickle of random bases, for --flame (never the licensed FLAME "
                                           "model). speech: the bundled real recording as DIR/speech.wav. For demos, "
                                           "tests and benchmarks.")
    sy.add_argument("out", metavar="DIR", help="output folder: new, empty or a corpus fxh-data synth wrote")
    sy.add_argument("--layout", choices=list(LAYOUTS), default=LAYOUTS[0], help="which corpus layout to write")
    sy.add_argument("--subjects", type=_checked(_subjects), default=None, metavar="N|LIST",
                    help="biwi: a count (the first N of F1–F8, M1–M6) or a list such as F1,M2 (default: 14); "
                         "vocaset, faceformer (up to 12), table, livelink, arkit-table (up to 6), artalk: a count "
                         "(2 by default; artalk: clips = subjects × sentences)")
    sy.add_argument("--sentences", type=_checked(_ranges), default=None, metavar="IDS",
                    help="biwi: sentence ids 1–80 (41–80 are the emotional e01–e40), e.g. 1-3,41-43 (default: 1-80); "
                         "vocaset, faceformer, livelink, arkit-table, artalk: 1–40 (1-2 by default)")
    sy.add_argument("--seconds", type=float_in(0, MAX_SECONDS, lo_open=True), default=SynthOptions.seconds,
                    metavar="SECONDS", help=f"mean sequence duration in seconds, at most {MAX_SECONDS} (BIWI's: about "
                                            "6.5)")
    sy.add_argument("--seed", type=int, default=SynthOptions.seed,
                    help="random seed: the same seed and options give the same bytes")
    sy.add_argument("--no-gaps", action="store_true", help="biwi: do not reproduce BIWI's missing sequences")
    sy.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    sy.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import os

    from fxh_data.prepare.synth import BIWI, SPEECH_NAME, LayoutOptions, SynthOptions, synth, synth_layout

    try:
        if args.layout != BIWI:
            n = args.subjects or "2"
            if not n.isdigit():
                raise argparse.ArgumentTypeError(f"--layout {args.layout} takes a count of subjects, not {n!r}")
            opts = LayoutOptions(int(n), _ranges(args.sentences or "1-2", range(1, 41)), args.seconds, args.seed)
            r = synth_layout(args.out, args.layout, opts)
            sequences = f"{r['sequences']} sequences, " if r["sequences"] else ""  # a rig, a model: none
            line = (f"SYNTHETIC {args.layout} layout in {args.out}: {r['files']} files, {sequences}"
                    f"{r['bytes'] / 1e6:.1f} MB" if r["synthetic"] else
                    f"wrote {os.path.join(args.out, SPEECH_NAME)}: the bundled real speech recording (FaceFormer's "
                    "demo/wav/test.wav, MIT; 11.5 s at 44.1 kHz)")
            print_result(args.json, r, line)
            return 0
        opts = SynthOptions(subjects=_subjects(args.subjects or "14"), sentences=_ranges(args.sentences or "1-80"),
                            seconds=args.seconds, seed=args.seed, gaps=not args.no_gaps)
    except argparse.ArgumentTypeError as exc:
        raise UsageError(str(exc)) from None
    summary = synth(args.out, opts, progress=not (args.quiet or args.json))
    missing = summary["missing_scans"]
    more = "…" if len(missing) > 6 else ""
    print_result(args.json, {"out": args.out, **summary},
                 f"SYNTHETIC BIWI-format corpus in {args.out}: {', '.join(summary['archives'])}; "
                 f"{summary['sequences']} sequences, {summary['frames']} frames, {summary['bytes'] / 1e6:.1f} MB; "
                 + (f"{len(missing)} scans left out as in BIWI ({', '.join(missing[:6])}{more})" if missing
                    else "no scans left out"))
    return 0
