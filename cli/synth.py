"""``fxh-data synth``: a synthetic BIWI-format corpus, clearly labelled synthetic."""

from __future__ import annotations

import argparse

from fxh_cli.options import float_in, print_result

EPILOG = """\
examples:
  fxh-data synth corpus/ --subjects 4 --sentences 1-3,37-40,41-43,77-80 --seconds 2
  fxh-data synth big/ --subjects 14 --sentences 1-80 --seconds 6.5   # full BIWI scale (~6.5 s a sequence)
"""
SENTENCES = range(1, 81)  # BIWI's sentence ids; 41–80 are the emotional e01–e40
MAX_SECONDS = 60


def _ranges(text: str) -> tuple[int, ...]:
    """Sentence ids such as '1-3,41-43': each within BIWI's 1–80."""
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
    if not out or not all(i in SENTENCES for i in out):
        raise argparse.ArgumentTypeError(f"{text!r}: sentence ids are 1–80 (41–80 are e01–e40)")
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


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from fxh_data.synth import SynthOptions

    sy = subparsers.add_parser("synth", help="write a synthetic BIWI-format corpus (clearly labelled synthetic)",
                               epilog=EPILOG,
                               description="Archives in BIWI's distributed layout built on the real BIWI topology, "
                                           "with lip motion driven by a real speech recording, for demos, tests and "
                                           "benchmarks.")
    sy.add_argument("out", metavar="DIR", help="output folder: new, empty or a synthetic corpus of fxh's")
    sy.add_argument("--subjects", type=_subjects, default="14", metavar="N|LIST",
                    help="a count (the first N of F1–F8, M1–M6) or a list such as F1,M2")
    sy.add_argument("--sentences", type=_ranges, default="1-80", metavar="IDS",
                    help="sentence ids 1–80 (41–80 are the emotional e01–e40), e.g. 1-3,41-43")
    sy.add_argument("--seconds", type=float_in(0, MAX_SECONDS, lo_open=True), default=SynthOptions.seconds,
                    metavar="SECONDS", help=f"mean sequence duration in seconds, at most {MAX_SECONDS} (BIWI's: about "
                                            "6.5)")
    sy.add_argument("--seed", type=int, default=SynthOptions.seed,
                    help="random seed: the same seed and options give the same bytes")
    sy.add_argument("--no-gaps", action="store_true", help="do not reproduce BIWI's missing sequences")
    sy.add_argument("--json", action="store_true", help="print what was written as one JSON object (no progress bar)")
    sy.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from fxh_data.synth import SynthOptions, synth

    summary = synth(args.out, SynthOptions(subjects=args.subjects, sentences=args.sentences, seconds=args.seconds,
                                           seed=args.seed, gaps=not args.no_gaps),
                    progress=not (args.quiet or args.json))
    missing = summary["missing_scans"]
    more = "…" if len(missing) > 6 else ""
    print_result(args.json, {"out": args.out, **summary},
                 f"SYNTHETIC BIWI-format corpus in {args.out}: {', '.join(summary['archives'])}; "
                 f"{summary['sequences']} sequences, {summary['frames']} frames, {summary['bytes'] / 1e6:.1f} MB; "
                 + (f"{len(missing)} scans left out as in BIWI ({', '.join(missing[:6])}{more})" if missing
                    else "no scans left out"))
    return 0
