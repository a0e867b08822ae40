"""``fxh-data fit``: a dataset of vertices as the weights of a blendshape rig that reproduce them,
each frame's residual in the manifest."""

from __future__ import annotations

import argparse

from fxh_cli.decode import RIG_HELP, add_output_options
from fxh_cli.options import float_in, print_result

EPILOG = """\
examples:
  fxh-data fit decoded/ --rig bs_skin.npz -o weights/
  fxh-data fit vocaset/ --rig FaceXModel/ -o weights/ --l2 0.001 --smooth 0.1 --json
"""
MAX_PENALTY = 1e6  # --l2 / --smooth at most: far past where the fit is all penalty


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    fi = subparsers.add_parser("fit", help="turn a dataset of vertices into a rig's weights (bounded least squares)",
                               epilog=EPILOG,
                               description="Write a new dataset of the same samples, splits and audio whose motion "
                                           "is, per frame, the rig's weights in [0, 1] that best reproduce the "
                                           "frame's vertices (in the corpus' raw units, which must be the rig's): "
                                           "exact bounded least squares, optionally with an L2 penalty on the "
                                           "weights and a penalty on their change between consecutive frames. Each "
                                           "frame's residual (RMS over the vertices of fitted − given, in the rig's "
                                           "units) goes into the manifest's derivation.")
    fi.add_argument("dataset", metavar="DIR", help="a prepared dataset of vertices on the rig's topology")
    fi.add_argument("--rig", required=True, metavar="RIG", help=RIG_HELP)
    fi.add_argument("--l2", type=float_in(0, MAX_PENALTY), default=0.0, metavar="X",
                    help="L2 (ridge) penalty X·Σ w², relative to the rig's mean squared delta: 1 makes a weight of 1 "
                         "cost what leaving an average delta unfitted costs; needed when channels are not "
                         "independent")
    fi.add_argument("--smooth", type=float_in(0, MAX_PENALTY), default=0.0, metavar="X",
                    help="temporal smoothness penalty X·Σ (w_t+1 − w_t)², in the same relative units (0: each frame "
                         "on its own, exact)")
    add_output_options(fi, "the weights dataset to write (a new or empty folder, or one of fxh's with --force)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.dataset.records import Derivation
    from fxh_data.errors import InputError, UsageError
    from fxh_data.motion.channels import WEIGHT_RANGE, channel_set_of
    from fxh_data.motion.fit import fit_weights
    from fxh_data.motion.representation import Representation
    from fxh_data.motion.rig import load_rig
    from fxh_data.prepare.derive import derive_dataset

    ds = PreparedDataset(args.dataset)
    rep = ds.manifest.motion
    if not rep.is_vertices:
        raise UsageError(f"{args.dataset} holds {rep.describe()}; fit turns vertices into weights")
    rig = load_rig(args.rig)
    if rig.vertices != rep.vertices:
        raise InputError(rig.source, f"a rig of {rig.vertices} vertices; the frames of {args.dataset} have "
                         f"{rep.vertices}", "unreadable")
    if rig.faces is not None and len(ds.faces) and _triangles(rig.faces) != _triangles(ds.faces):
        raise InputError(rig.source, f"another topology of {rig.vertices} vertices: its triangles are not those of "
                         f"{args.dataset}", "unreadable")
    out_rep = Representation.weights_of(rig.names, channel_set_of(rig.names).name, WEIGHT_RANGE)

    def transform(sample):
        fit = fit_weights(rig, ds.to_raw(sample.subject, sample.vertices, sample.framestats).astype(np.float32),
                          l2=args.l2, smooth=args.smooth, bounds=WEIGHT_RANGE)
        return fit.weights, fit.residual

    derivation = Derivation(operation="fit", source_manifest_sha256=ds.manifest.manifest_sha256, file=args.rig,
                            sha256=rig.sha256, options={"l2": args.l2, "smooth": args.smooth,
                                                        "bounds": list(WEIGHT_RANGE)})
    result = derive_dataset(ds, args.out, out_rep, transform, derivation, force=args.force, jobs=args.jobs,
                            progress=not (args.quiet or args.json))
    m = result.manifest
    frames = np.concatenate([np.asarray(r, np.float64) for r in m.derivation.residual.values()])
    summary = {"mean": float(frames.mean()), "max": float(frames.max())} if len(frames) else {}
    print_result(args.json, {"out": args.out, "samples": len(m.samples), "frames": len(frames),
                             "representation": out_rep.to_json(), "residual": summary,
                             "derivation": {k: v for k, v in m.derivation.to_json().items() if k != "residual"}},
                 f"fitted {len(m.samples)} samples ({len(frames)} frames) of {rep.describe()} to {out_rep.describe()} "
                 f"into {args.out}: residual mean {summary.get('mean', 0.0):.3g}, max {summary.get('max', 0.0):.3g} "
                 "(rig units, RMS over the vertices); validated")
    return 0


def _triangles(faces) -> set[tuple[int, ...]]:
    """A mesh's triangles as a set, each its vertex indices sorted: the same topology whatever the
    order of faces or of a face's corners."""
    import numpy as np

    return set(map(tuple, np.sort(np.asarray(faces, np.int64), axis=1).tolist()))

