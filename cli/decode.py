"""``fxh-data decode``: a dataset of weights (or FLAME parameters) as vertices on a rig's (or the
model's) topology, so that every vertex feature (metrics, previews, exports) works on it."""

from __future__ import annotations

import argparse
import os

from fxh_cli.options import ALL_CORES, int_in, print_result
from fxh_data.progress import MAX_JOBS

EPILOG = """\
examples:
  fxh-data decode arkit/ --rig FaceXModel/ -o arkit_vertices/     # ICT-FaceKit's folder of OBJs
  fxh-data decode arkit/ --rig bs_skin.npz -o arkit_vertices/     # an Audio2Face-3D blendshape rig
  fxh-data decode arkit/ --rig head.glb -o arkit_vertices/ --json # a glTF's morph targets
  fxh-data decode artalk/ --flame generic_model.pkl -o artalk_vertices/
"""
RIG_HELP = ("a blendshape rig: a folder of OBJs (a neutral, generic_neutral_mesh.obj or neutral.obj, and one "
            "<channel>.obj each, as ICT-FaceKit ships; its vertex_indices.json's 'expressions' are the channels "
            "where it has one), a .gltf/.glb whose one morphed mesh names its targets in extras.targetNames, or an "
            "Audio2Face-3D blendshape .npz (poseNames, neutral, one delta per pose)")
SOURCE_REPRESENTATION = "source_representation"  # the derivation option: what the decoded dataset held (JSON)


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


def add_output_options(p: argparse.ArgumentParser, out_help: str) -> None:
    """-o, --force, --jobs, --json, --quiet: what decode and fit share."""
    p.add_argument("-o", "--out", required=True, metavar="OUT", help=out_help)
    p.add_argument("--force", action="store_true", help="replace the dataset OUT holds already")
    p.add_argument("-j", "--jobs", type=int_in(1, MAX_JOBS), default=ALL_CORES, metavar="N",
                   help="shards written at once (default: all cores)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fxh_data.dataset.reader import PreparedDataset
    from fxh_data.dataset.records import Derivation
    from fxh_data.errors import UsageError
    from fxh_data.motion.representation import FLAME, PARAMETERS, WEIGHTS, Representation
    from fxh_data.prepare.derive import derive_dataset

    ds = PreparedDataset(args.dataset)
    rep = ds.manifest.motion
    if rep.kind == WEIGHTS:
        if args.rig is None:
            raise UsageError(f"{args.dataset} holds weights ({rep.describe()}): decode them with --rig")
        from fxh_data.motion.rig import load_rig

        rig = load_rig(args.rig).ordered(rep.channels)  # the dataset's channels by name, in its order
        out_rep = Representation.vertices_of(rig.vertices, topology=rig_topology(args.rig))
        file, sha256, faces = args.rig, rig.sha256, rig.faces
        neutral = rig.neutral.astype(np.float64)

        def transform(sample):
            return rig.decode(sample.motion)

        def template(subject):
            return neutral
    elif rep.kind == PARAMETERS:
        if args.flame is None:
            raise UsageError(f"{args.dataset} holds FLAME parameters ({rep.describe()}): decode them with --flame")
        from fxh_data.motion.flame import load_flame

        model = load_flame(args.flame)
        out_rep = Representation.vertices_of(len(model.v_template), topology=FLAME)
        file, sha256, faces = args.flame, model.sha256, model.faces
        rest = np.zeros((1, rep.width), np.float32)  # a frame at rest: no expression, every joint at 0

        def transform(sample):  # each subject's own head (its shape coefficients), the mean head for shape 0
            return model.decode(sample.motion, rep, ds.shape(sample.subject))

        def template(subject):
            return model.decode(rest, rep, ds.shape(subject))[0]
    else:
        raise UsageError(f"{args.dataset} holds vertices already ({rep.describe()}); decode turns weights or "
                         "parameters into vertices")
    derivation = Derivation(operation="decode", source_manifest_sha256=ds.manifest.manifest_sha256,
                            file=file, sha256=sha256, options={SOURCE_REPRESENTATION: rep.to_json()})
    result = derive_dataset(ds, args.out, out_rep, transform, derivation, template=template, faces=faces,
                            force=args.force, jobs=args.jobs, progress=not (args.quiet or args.json))
    m = result.manifest
    print_result(args.json, {"out": args.out, "samples": len(m.samples), "frames": sum(r.frames for r in m.samples),
                             "representation": out_rep.to_json(), "derivation": m.derivation.to_json()},
                 f"decoded {len(m.samples)} samples ({sum(r.frames for r in m.samples)} frames) of {rep.describe()} "
                 f"into {args.out}: {out_rep.describe()}; validated")
    return 0


def rig_topology(path: str) -> str:
    """A decoded dataset's topology name: the rig's, 'rig:' and its file or folder name without suffix."""
    return "rig:" + os.path.splitext(os.path.basename(os.path.normpath(path)))[0]
