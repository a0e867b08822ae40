"""``fxh-data fit``: a dataset of vertices as the weights of a blendshape rig (``--rig``) or the
FLAME parameters (``--flame``) that reproduce them, each frame's residual in the manifest."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

from fxh_cli.decode import RIG_HELP, SOURCE_REPRESENTATION, add_output_options
from fxh_cli.options import float_in, int_in, print_result

EPILOG = """\
examples:
  fxh-data fit decoded/ --rig bs_skin.npz -o weights/
  fxh-data fit vocaset/ --rig FaceXModel/ -o weights/ --l2 0.001 --smooth 0.1 --json
  fxh-data fit artalk_vertices/ --flame flame2023.pkl -o artalk_again/
  fxh-data fit vocaset/ --flame generic_model.pkl -o vocaset_flame/ --exp 50 --pose-joints global,neck,jaw
"""
MAX_PENALTY = 1e6  # --l2 / --smooth at most: far past where the fit is all penalty
NO_JOINTS = "none"  # --pose-joints none: expression only
FIT_BLAS_THREADS = 1  # OpenBLAS threads during a FLAME fit (threadpoolctl: more only spin on a busy machine)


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
    import numpy as np

    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.errors import UsageError
    from fxh_data.prepare.derive import derive_dataset

    ds = PreparedDataset(args.dataset)
    rep = ds.manifest.motion
    if not rep.is_vertices:
        raise UsageError(f"{args.dataset} holds {rep.describe()}; fit turns vertices into "
                         f"{'weights' if args.rig else 'FLAME parameters'}")
    wrong = [f"--{n.replace('_', '-')}" for n in (("exp", "pose_joints", "shape", "flame_version") if args.rig
                                                   else ("l2", "smooth")) if getattr(args, n) is not None]
    if wrong:
        raise UsageError(f"{', '.join(wrong)}: {'--flame' if args.rig else '--rig'} options")
    fit = _rig_fit(args, ds) if args.rig else _flame_fit(args, ds)
    with fit.limit():
        result = derive_dataset(ds, args.out, fit.representation, fit.transform, fit.derivation,
                                shapes=fit.shapes, force=args.force, jobs=args.jobs,
                                progress=not (args.quiet or args.json))
    m = result.manifest
    frames = np.concatenate([np.asarray(r, np.float64) for r in m.derivation.residual.values()])
    summary = {"mean": float(frames.mean()), "max": float(frames.max())} if len(frames) else {}
    out_rep = fit.representation
    print_result(args.json, {"out": args.out, "samples": len(m.samples), "frames": len(frames),
                             "representation": out_rep.to_json(), "residual": summary,
                             "derivation": {k: v for k, v in m.derivation.to_json().items() if k != "residual"}},
                 f"fitted {len(m.samples)} samples ({len(frames)} frames) of {rep.describe()} to {out_rep.describe()} "
                 f"into {args.out}: residual mean {summary.get('mean', 0.0):.3g}, max {summary.get('max', 0.0):.3g} "
                 f"({'rig units' if args.rig else 'metres'}, RMS over the vertices); validated")
    return 0


@dataclass(frozen=True)
class _Fit:
    """What derive_dataset needs for one kind of fit: the output ``representation``, the
    ``transform`` (sample → (motion (T, C), residual (T,))), the ``derivation``, each subject's
    ``shapes`` (None: none kept), and the OpenBLAS threads the fit runs on (``blas``: None, as set)."""

    representation: object
    transform: Callable
    derivation: object
    shapes: Callable | None = None
    blas: int | None = None

    def limit(self):
        from contextlib import nullcontext

        from threadpoolctl import threadpool_limits

        return nullcontext() if self.blas is None else threadpool_limits(self.blas, user_api="blas")


def _rig_fit(args: argparse.Namespace, ds) -> _Fit:
    import numpy as np

    from fxh_data.dataset.records import Derivation
    from fxh_data.errors import InputError
    from fxh_data.motion.channels import CUSTOM, WEIGHT_RANGE, channel_set_of
    from fxh_data.motion.fit import fit_weights
    from fxh_data.motion.representation import Representation
    from fxh_data.motion.rig import load_rig

    rep = ds.manifest.motion
    l2, smooth = args.l2 or 0.0, args.smooth or 0.0
    rig = load_rig(args.rig)
    if rig.vertices != rep.vertices:
        raise InputError(rig.source, f"a rig of {rig.vertices} vertices; the frames of {args.dataset} have "
                         f"{rep.vertices}", "unreadable")
    _same_topology(rig.source, rig.faces, rig.vertices, ds, args.dataset)
    known = channel_set_of(rig.names)
    if known.name != CUSTOM:  # the weights of a known set in its canonical order, whatever the rig's
        rig = rig.ordered(known.names)

    def transform(sample):
        fit = fit_weights(rig, ds.to_raw(sample.subject, sample.vertices, sample.framestats).astype(np.float32),
                          l2=l2, smooth=smooth, bounds=WEIGHT_RANGE)
        return fit.weights, fit.residual

    derivation = Derivation(operation="fit", source_manifest_sha256=ds.manifest.manifest_sha256, file=args.rig,
                            sha256=rig.sha256, options={"l2": l2, "smooth": smooth, "bounds": list(WEIGHT_RANGE)})
    return _Fit(Representation.weights_of(rig.names, known.name, WEIGHT_RANGE), transform, derivation)


def _flame_fit(args: argparse.Namespace, ds) -> _Fit:

    from fxh_data.dataset.records import Derivation
    from fxh_data.errors import InputError
    from fxh_data.motion.flame import FLAME_VERTICES, fit_flame, load_flame
    from fxh_data.motion.representation import FLAME_KEPT_DEFAULT, FLAME_MAX_EXP, FLAME_MAX_SHAPE, Representation

    rep = ds.manifest.motion
    model = load_flame(args.flame)
    if rep.vertices != FLAME_VERTICES:
        raise InputError(args.flame, f"FLAME's topology has {FLAME_VERTICES} vertices; the frames of {args.dataset} "
                         f"have {rep.vertices}", "unreadable")
    _same_topology(args.flame, model.faces, FLAME_VERTICES, ds, args.dataset)
    was = _decoded_from(ds)
    def option(name: str, default):  # given, else as decoded from, else the default
        return getattr(args, name) if getattr(args, name) is not None else getattr(was, name) if was else default

    version = args.flame_version or (was.version if was else "2020" if model.chumpy else "2023")
    out_rep = Representation.flame(version, option("exp", FLAME_MAX_EXP), option("pose_joints", FLAME_KEPT_DEFAULT),
                                   option("shape", FLAME_MAX_SHAPE))
    shapes = {s: _shape_of(model, ds.template(s, raw=True), out_rep.shape) for s in ds.subjects}

    def transform(sample):
        vertices = ds.to_raw(sample.subject, sample.vertices, sample.framestats)
        fit = fit_flame(model, vertices, out_rep, shapes[sample.subject] if out_rep.shape else None)
        return fit.params, fit.residual

    derivation = Derivation(operation="fit", source_manifest_sha256=ds.manifest.manifest_sha256, file=args.flame,
                            sha256=model.sha256, options={"exp": out_rep.exp, "pose_joints": list(out_rep.pose_joints),
                                                          "shape": out_rep.shape, "version": version})
    return _Fit(out_rep, transform, derivation, shapes=shapes.__getitem__ if out_rep.shape else None,
                blas=FIT_BLAS_THREADS)


def _decoded_from(ds):
    """The FLAME parameters representation ``ds`` was decoded from (fxh-data decode records it), else None."""
    from fxh_data.motion.representation import PARAMETERS, Representation

    d = ds.manifest.derivation
    recorded = d.options.get(SOURCE_REPRESENTATION) if d is not None and d.operation == "decode" else None
    if recorded is None:
        return None
    was = Representation.from_json(recorded, f"{ds.folder}: derivation.options.{SOURCE_REPRESENTATION}")
    return was if was.kind == PARAMETERS else None


def _shape_of(model, template, count: int):
    """A subject's (count,) float32 shape coefficients: least squares of its rest mesh ``template``
    (V, 3), metres, less the model's mean head, on the first ``count`` shape directions."""
    import numpy as np

    if not count:
        return None
    dirs = model.shapedirs[:, :, :count].reshape(-1, count)
    return np.linalg.lstsq(dirs, (np.asarray(template, np.float64) - model.v_template).reshape(-1),
                           rcond=None)[0].astype(np.float32)


def _same_topology(label: str, faces, vertices: int, ds, dataset: str) -> None:
    """InputError naming ``label`` when ``faces`` (F, 3) of a mesh of ``vertices`` are not ``ds``'s
    triangles (where both have some)."""
    from fxh_data.errors import InputError

    if faces is not None and len(ds.faces) and _triangles(faces) != _triangles(ds.faces):
        raise InputError(label, f"another topology of {vertices} vertices: its triangles are not those of "
                         f"{dataset}", "unreadable")


def _triangles(faces) -> set[tuple[int, ...]]:
    """A mesh's triangles as a set, each its vertex indices sorted: the same topology whatever the
    order of faces or of a face's corners."""
    import numpy as np

    return set(map(tuple, np.sort(np.asarray(faces, np.int64), axis=1).tolist()))
