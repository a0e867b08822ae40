"""``fxh-data fit``: a dataset of vertices as the weights of a blendshape rig (``--rig``) or the
FLAME parameters (``--flame``) that reproduce them, each frame's residual in the manifest."""

from __future__ import annotations

import argparse

from fxh_cli.options import RIG_HELP, add_output_options, float_in, int_in, output_of, print_result

EPILOG = """\
examples:
  fxh-data fit decoded/ --rig bs_skin.npz -o weights/
  fxh-data fit vocaset/ --rig FaceXModel/ -o weights/ --l2 0.001 --smooth 0.1 --json
  fxh-data fit artalk_vertices/ --flame flame2023.pkl -o artalk_again/
  fxh-data fit vocaset/ --flame generic_model.pkl -o vocaset_flame/ --exp 50 --pose-joints global,neck,jaw
"""
MAX_PENALTY = 1e6  # --l2 / --smooth at most: far past where the fit is all penalty
NO_JOINTS = "none"  # --pose-joints none: expression only


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from fxh_data.motion.representation import (
        FLAME_JOINTS,
        FLAME_KEPT_DEFAULT,
        FLAME_MAX_EXP,
        FLAME_MAX_SHAPE,
        FLAME_VERSIONS,
    )

    fi = subparsers.add_parser("fit", help="turn a dataset of vertices into a rig's weights or FLAME parameters",
                               epilog=EPILOG,
                               description="Write a new dataset of the same samples, splits and audio whose motion "
                                           "is, per frame, what best reproduces the frame's vertices (in the corpus' "
                                           "raw units, which must be the rig's or the model's: FLAME's are metres). "
                                           "--rig: the rig's weights in [0, 1] (a known channel set's, ARKit-52's, "
                                           "in its canonical order): exact bounded least squares, optionally with an "
                                           "L2 penalty on the weights and a penalty on their change between "
                                           "consecutive frames. --flame: FLAME's expression coefficients and the "
                                           "kept joints' rotations (Levenberg–Marquardt on the exact Jacobian) of "
                                           "each subject's own head, its shape coefficients fitted to the subject's "
                                           "template. Each frame's residual (RMS over the vertices of fitted − "
                                           "given, in the rig's or model's units) goes into the manifest's "
                                           "derivation.")
    fi.add_argument("dataset", metavar="DIR", help="a prepared dataset of vertices on the rig's (or FLAME's) topology")
    model = fi.add_mutually_exclusive_group(required=True)
    model.add_argument("--rig", metavar="RIG", help=f"fit weights of {RIG_HELP}")
    model.add_argument("--flame", metavar="MODEL.pkl",
                       help="fit FLAME parameters of your FLAME model (generic_model.pkl of FLAME 2020, "
                            "flame2023.pkl) to vertices on FLAME's topology (5023 vertices, the model's triangles)")
    rig = fi.add_argument_group("--rig options")
    rig.add_argument("--l2", type=float_in(0, MAX_PENALTY), default=None, metavar="X",
                     help="L2 (ridge) penalty X·Σ w², relative to the rig's mean squared delta: 1 makes a weight of "
                          "1 cost what leaving an average delta unfitted costs; needed when channels are not "
                          "independent (default 0)")
    rig.add_argument("--smooth", type=float_in(0, MAX_PENALTY), default=None, metavar="X",
                     help="temporal smoothness penalty X·Σ (w_t+1 − w_t)², in the same relative units (default 0: "
                          "each frame on its own, exact)")
    flame = fi.add_argument_group("--flame options (default: those of the parameters DIR was decoded from, where "
                                  "fxh-data decode made it)")
    flame.add_argument("--exp", type=int_in(0, FLAME_MAX_EXP), default=None, metavar="N",
                       help=f"expression coefficients to fit, 0 to {FLAME_MAX_EXP} (default {FLAME_MAX_EXP})")
    flame.add_argument("--pose-joints", type=_joints, default=None, metavar="J,J",
                       help=f"the joints whose rotation (axis-angle, radians) is fitted, of {', '.join(FLAME_JOINTS)}, "
                            f"comma-separated, or {NO_JOINTS}; the others stay at rest (default "
                            f"{','.join(FLAME_KEPT_DEFAULT)})")
    flame.add_argument("--shape", type=int_in(0, FLAME_MAX_SHAPE), default=None, metavar="N",
                       help="shape coefficients per subject, least squares of the subject's template (at rest) on "
                            f"the model's first N shape directions; 0: the model's mean head (default "
                            f"{FLAME_MAX_SHAPE})")
    flame.add_argument("--flame-version", choices=FLAME_VERSIONS, default=None,
                       help="the FLAME version the parameters are recorded as (default: the model file's: 2020 for "
                            "a chumpy pickle, generic_model.pkl; 2023 for numpy arrays, flame2023.pkl)")
    add_output_options(fi, "the weights or parameters dataset to write (a new or empty folder, or one of fxh's with "
                           "--force)")


def _joints(text: str) -> tuple[str, ...]:
    """--pose-joints: FLAME joint names, comma-separated, each once; 'none' for none."""
    from fxh_data.motion.representation import FLAME_JOINTS

    if text == NO_JOINTS:
        return ()
    names = tuple(t.strip() for t in text.split(","))
    unknown = [n for n in names if n not in FLAME_JOINTS]
    if unknown or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text!r}: expected FLAME joints of {', '.join(FLAME_JOINTS)}, each once, "
                                         f"comma-separated (or {NO_JOINTS})")
    return names


def run(args: argparse.Namespace) -> int:
    from fxh_data.errors import UsageError
    from fxh_data.motion.convert import FlameFitOptions, fit_dataset

    wrong = [f"--{n.replace('_', '-')}" for n in (("exp", "pose_joints", "shape", "flame_version") if args.rig
                                                   else ("l2", "smooth")) if getattr(args, n) is not None]
    if wrong:
        raise UsageError(f"{', '.join(wrong)}: {'--flame' if args.rig else '--rig'} options")
    r = fit_dataset(args.dataset, output_of(args), rig=args.rig, flame=args.flame, l2=args.l2 or 0.0,
                    smooth=args.smooth or 0.0,
                    flame_options=FlameFitOptions(args.exp, args.pose_joints, args.shape, args.flame_version))
    m, frames = r.manifest, r.residual
    summary = {"mean": float(frames.mean()), "max": float(frames.max())} if len(frames) else {}
    print_result(args.json, {"out": args.out, "samples": len(m.samples), "frames": len(frames),
                             "representation": r.representation.to_json(), "residual": summary,
                             "derivation": {k: v for k, v in m.derivation.to_json().items() if k != "residual"}},
                 f"fitted {len(m.samples)} samples ({len(frames)} frames) of {r.source.describe()} to "
                 f"{r.representation.describe()} into {args.out}: residual mean {summary.get('mean', 0.0):.3g}, "
                 f"max {summary.get('max', 0.0):.3g} ({'rig units' if args.rig else 'metres'}, RMS over the "
                 "vertices); validated")
    return 0
