"""What the commands share: the parser (one-line usage errors, defaults in help), argparse types
for numeric options, checked at parse time (one line, exit 2, nothing done), and how a result is
printed."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import textwrap

_SAYS_DEFAULT = re.compile(r"\bdefault\b")  # a help text that already says its default (or why there is none)


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_float(text: str) -> float:
    value = _number(text, float)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number above 0")
    return value


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs keep their lines (examples, indented, as written; each other line a
    paragraph, wrapped to the terminal), and after each option's help its default,
    ``(default: X)``, as ArgumentDefaultsHelpFormatter does, but not where there is none to show
    (no default, a flag that is off) nor where the help already says it."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "".join(line + "\n" if not line or line[0].isspace() else
                       textwrap.fill(line, width, initial_indent=indent, subsequent_indent=indent) + "\n"
                       for line in text.splitlines())

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (action.default is None or action.default is False or action.default is argparse.SUPPRESS
                or not (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))
                or "%(default)" in text or _SAYS_DEFAULT.search(text)):
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (``prog: error: …``) and exit status 2;
    the full usage is one ``--help`` away. Every command and subcommand has ``--version``, and
    help shows defaults (``HelpFormatter``)."""

    def __init__(self, *args, **kwargs) -> None:
        from fxh_data import __version__

        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.add_argument("--version", action="version", version=f"%(prog)s (fxh) {__version__}",
                          help="print the version and exit")

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def int_in(lo: int, hi: int):
    """An argparse type: an integer from ``lo`` to ``hi`` (a bound keeps an absurd value from
    becoming an overflow, a giant allocation or a hang)."""

    def parse(text: str) -> int:
        value = _number(text, int)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} must be an integer from {lo} to {hi}")
        return value

    return parse


def float_in(lo: float, hi: float, lo_open: bool = False):
    """An argparse type: a finite number in [lo, hi] (or (lo, hi] with ``lo_open``)."""

    def parse(text: str) -> float:
        value = _number(text, float)
        if value > hi or value < lo or (lo_open and value == lo):
            raise argparse.ArgumentTypeError(f"{text!r} must be a number {'above' if lo_open else 'from'} {lo:g} "
                                             f"{'and at most' if lo_open else 'to'} {hi:g}")
        return value

    return parse


ALL_CORES = os.cpu_count() or 1


def print_result(as_json: bool, document: dict, line: str) -> None:
    """What a command did: as one JSON object with --json, else the line."""
    print(json.dumps(document, indent=1) if as_json else line)


def add_timeout(parser: argparse.ArgumentParser) -> None:
    """``--timeout SECONDS``, for a command that reads a dataset at a URL (``fxh_data.dataset.remote``)."""
    from fxh_data.dataset.remote import DEFAULT_TIMEOUT_S, MAX_TIMEOUT_S, MIN_RATE, TIMEOUT_ENV

    parser.add_argument("--timeout", type=float_in(0, MAX_TIMEOUT_S, lo_open=True), default=None, metavar="SECONDS",
                        help=f"a URL's server is given up on when silent this long, or slower than {MIN_RATE} bytes a "
                             f"second over this long (default: ${TIMEOUT_ENV}, else {DEFAULT_TIMEOUT_S:g})")


RIG_HELP = ("a blendshape rig: a folder of OBJs (a neutral, generic_neutral_mesh.obj or neutral.obj, and one "
            "<channel>.obj each, as ICT-FaceKit ships; its vertex_indices.json's 'expressions' are the channels "
            "where it has one), a .gltf/.glb whose one morphed mesh names its targets in extras.targetNames, or an "
            "Audio2Face-3D blendshape .npz (poseNames, neutral, one delta per pose)")


def add_output_options(p: argparse.ArgumentParser, out_help: str) -> None:
    """-o, --force, --jobs, --json, --quiet: what fxh-data decode and fit share."""
    from fxh_data.progress import MAX_JOBS

    p.add_argument("-o", "--out", required=True, metavar="OUT", help=out_help)
    p.add_argument("--force", action="store_true", help="replace the dataset OUT holds already")
    p.add_argument("-j", "--jobs", type=int_in(1, MAX_JOBS), default=ALL_CORES, metavar="N",
                   help="shards written at once (default: all cores)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def output_of(args: argparse.Namespace):
    """decode's and fit's output options as ``fxh_data.motion.convert.Output``."""
    from fxh_data.motion.convert import Output

    return Output(args.out, args.force, args.jobs, not (args.quiet or args.json))

