"""``fxh-data decode``: a dataset of weights (or FLAME parameters) as vertices on a rig's (or the
model's) topology, so that every vertex feature (metrics, previews, exports) works on it."""

from __future__ import annotations

import argparse

from fxh_cli.options import RIG_HELP, add_output_options, output_of, print_result

EPILOG = """\
examples:
  fxh-data decode arkit/ --rig FaceXModel/ -o arkit_vertices/     # ICT-FaceKit's folder of OBJs
  fxh-data decode arkit/ --rig bs_skin.npz -o arkit_vertices/     # an Audio2Face-3D blendshape rig
  fxh-data decode arkit/ --rig head.glb -o arkit_vertices/ --json # a glTF's morph targets
  fxh-data decode artalk/ --flame generic_model.pkl -o artalk_vertices/
"""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    de = subparsers.add_parser("decode", help="turn a dataset of weights or FLAME parameters into vertices",
                               epilog=EPILOG,
                               description="Write a new dataset of the same samples, splits and audio whose motion "
                                           "is the vertices the rig (or FLAME model) gives for each frame: neutral + "
                                           "Σ weight · delta, the channels matched to the rig's by name (case "
                                           "aside), whatever their order. The manifest's derivation records the "
                                           "source dataset, its representation and the rig's sha256.")
    de.add_argument("dataset", metavar="DIR", help="a prepared dataset of weights (or of FLAME parameters)")
    model = de.add_mutually_exclusive_group(required=True)
    model.add_argument("--rig", metavar="RIG", help=f"for a weights dataset: {RIG_HELP}")
    model.add_argument("--flame", metavar="MODEL.pkl",
                       help="for a FLAME parameters dataset: your FLAME model (generic_model.pkl of FLAME 2020, "
                            "flame2023.pkl), read without chumpy and without unpickling anything but its arrays")
    add_output_options(de, "the vertex dataset to write (a new or empty folder, or one of fxh's with --force)")


def run(args: argparse.Namespace) -> int:
    from fxh_data.motion.convert import decode_dataset

    r = decode_dataset(args.dataset, output_of(args), rig=args.rig, flame=args.flame)
    m = r.manifest
    print_result(args.json, {"out": args.out, "samples": len(m.samples), "frames": r.frames,
                             "representation": r.representation.to_json(), "derivation": m.derivation.to_json()},
                 f"decoded {len(m.samples)} samples ({r.frames} frames) of {r.source.describe()} "
                 f"into {args.out}: {r.representation.describe()}; validated")
    return 0
