"""``fxh-data``: prepare, validate, inspect and synthesise face-animation datasets. Each command is
a module of this package (``add_parser``, ``run``); this one assembles them."""

from __future__ import annotations

import argparse
import sys

from fxh_cli import decode, export, fit, inspect, prepare, preview, synth, validate
from fxh_cli.errors import run_command
from fxh_cli.options import Parser

DESCRIPTION = ("Turn a speech-driven 3D face animation corpus (BIWI, VOCASET, the trainers' layout, mesh "
               "sequences) into checksummed training shards, prove them intact, and export, preview or "
               "synthesise data. Each command has its own --help, with examples.")
EPILOG = """\
the usual order:
  fxh-data synth corpus/ --subjects 4 --sentences 1-3,37-40,41-43,77-80 --seconds 2
  fxh-data prepare corpus/faces0*.tgz corpus/rest.tgz -o prepared/ --jobs 2
  fxh-data validate prepared/
  fxh-data inspect prepared/
  fxh-data export prepared/ -o faceformer/ --naming codetalker
  fxh-data preview prepared/ --key F2_41 -o F2_41.mp4
  fxh-data decode weights/ --rig bs_skin.npz -o vertices/
  fxh-data fit vertices/ --rig bs_skin.npz -o weights/
"""
COMMANDS = {m.__name__.rsplit(".", 1)[1]: m for m in (prepare, validate, inspect, export, preview, synth, decode,
                                                     fit)}


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="fxh-data", description=DESCRIPTION, epilog=EPILOG)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS.values():
        command.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    prog = f"fxh-data {args.command}"
    command = COMMANDS[args.command]
    # prefer preview: matplotlib's extra, as fxh-data's commands never need the model extra
    return run_command(prog, lambda: command.run(args), prefer="preview",
                       resume_hint=lambda: getattr(command, "RESUME_HINT", ""))


if __name__ == "__main__":
    sys.exit(main())
