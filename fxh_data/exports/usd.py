"""Universal Scene Description (.usd, the binary crate; usd-core's ``pxr``) of one sequence.

Vertex data: one ``UsdGeomMesh`` (``/Face``, the default prim) on the dataset's triangles
(``subdivisionScheme`` none: a scanned mesh, not a subdivision cage), its ``points`` and
``extent`` time-sampled, frame t at time code t, the stage's ``timeCodesPerSecond`` and
``framesPerSecond`` the dataset's fps, time codes 0 to T − 1. Channel data (a rig's blend shapes
driven by a weights sequence): UsdSkel's blend shapes, ``/Face`` a ``SkelRoot`` holding
``Skeleton`` (one ``root`` joint at the identity, as importers want a skeleton to bind), its
``SkelAnimation`` ``Animation`` (``blendShapes``: the channel names; ``blendShapeWeights``
time-sampled) and the ``Mesh`` ``Mesh`` at the rig's neutral, bound to both, with one
``BlendShape`` child per channel whose ``offsets`` are the rig's deltas (the prim named by
``Tf.MakeValidIdentifier``; the token in ``skel:blendShapes`` is the channel's name).

Coordinates are glTF's space where the dataset's units and axes are known (``vat.to_gltf``:
metres, +Y up, the face looking along +Z, which is USD's camera looking down −Z at it), with
``metersPerUnit`` 1 and ``upAxis`` Y; elsewhere the raw coordinates, with neither authored (the
stage's ``customLayerData`` says ``fxh:units``).
"""

from __future__ import annotations

import numpy as np

from fxh_data.corpora import CorpusSpace
from fxh_data.exports.vat import to_gltf
from fxh_data.io.atomic import replacing

ROOT_JOINT = "root"


def _space(space: CorpusSpace | None) -> tuple[np.ndarray, str]:
    """The matrix from raw coordinates to the file's and the units' name."""
    return to_gltf(space), "raw units" if space is None else "unitless" if space.metres is None else "m"


def _stage(t: int, fps: float, space: CorpusSpace | None, units: str):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    stage.SetTimeCodesPerSecond(float(fps))
    stage.SetFramesPerSecond(float(fps))
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(t - 1, 0))
    if space is not None:
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        if space.metres is not None:
            UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
    stage.GetRootLayer().customLayerData = {"fxh:units": units, "fxh:frames": t, "fxh:fps": float(fps)}
    return stage


def _mesh(stage, path: str, rest: np.ndarray, faces: np.ndarray):
    from pxr import UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    f = np.asarray(faces, np.int32)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(rest, np.float32)))
    mesh.CreateExtentAttr(_extent(rest))
    return mesh


def _extent(points: np.ndarray):
    from pxr import Vt

    p = np.asarray(points, np.float32)
    return Vt.Vec3fArray.FromNumpy(np.stack([p.min(0), p.max(0)]))


def _save(stage, path: str) -> None:
    with replacing(path, ".usd") as tmp:  # the crate format by the suffix
        stage.GetRootLayer().Export(tmp)


def write_usd_points(path: str, frames: np.ndarray, rest: np.ndarray, faces: np.ndarray, fps: float,
                     space: CorpusSpace | None) -> dict:
    """Write the (T, V, 3) raw ``frames`` as ``/Face``'s time-sampled points (its default points:
    the (V, 3) ``rest`` mesh); returns the record of what was written."""
    from pxr import Vt

    raw_to_out, units = _space(space)
    out = (np.asarray(frames, np.float64) @ raw_to_out.T).astype(np.float32)
    stage = _stage(len(out), fps, space, units)
    mesh = _mesh(stage, "/Face", np.asarray(rest, np.float64) @ raw_to_out.T, faces)
    stage.SetDefaultPrim(mesh.GetPrim())
    points, extent = mesh.GetPointsAttr(), mesh.GetExtentAttr()
    for t, frame in enumerate(out):
        points.Set(Vt.Vec3fArray.FromNumpy(frame), float(t))
        extent.Set(_extent(frame), float(t))
    _save(stage, path)
    return {"frames": len(out), "vertices": out.shape[1], "fps": float(fps), "units": units,
            "blend_shapes": [], "prim": "/Face"}


def write_usd_blend_shapes(path: str, neutral: np.ndarray, deltas: np.ndarray, names: tuple[str, ...],
                           weights: np.ndarray, faces: np.ndarray, fps: float, space: CorpusSpace | None) -> dict:
    """Write a rig's raw (V, 3) ``neutral`` and (C, V, 3) ``deltas``, named ``names``, driven by
    the (T, C) ``weights`` (the rig's order) as UsdSkel blend shapes (module docstring)."""
    from pxr import Gf, Sdf, Tf, UsdSkel, Vt

    raw_to_out, units = _space(space)
    w = np.asarray(weights, np.float32)
    stage = _stage(len(w), fps, space, units)
    root = UsdSkel.Root.Define(stage, "/Face")
    stage.SetDefaultPrim(root.GetPrim())
    skeleton = UsdSkel.Skeleton.Define(stage, "/Face/Skeleton")
    skeleton.CreateJointsAttr([ROOT_JOINT])
    skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    anim = UsdSkel.Animation.Define(stage, "/Face/Animation")
    anim.CreateBlendShapesAttr(list(names))
    shapes_weights = anim.CreateBlendShapeWeightsAttr()
    for t, row in enumerate(w):
        shapes_weights.Set(Vt.FloatArray.FromNumpy(row), float(t))
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    mesh = _mesh(stage, "/Face/Mesh", np.asarray(neutral, np.float64) @ raw_to_out.T, faces)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([0]))
    binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(Vt.FloatArray([1.0]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    binding.CreateBlendShapesAttr(list(names))
    targets, used = [], set()
    offsets = (np.asarray(deltas, np.float64) @ raw_to_out.T).astype(np.float32)
    for name, offset in zip(names, offsets, strict=True):
        prim_name = base = Tf.MakeValidIdentifier(name)
        n = 1
        while prim_name in used:
            n += 1
            prim_name = f"{base}_{n}"
        used.add(prim_name)
        shape = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(prim_name))
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(offset))
        targets.append(shape.GetPath())
    binding.CreateBlendShapeTargetsRel().SetTargets([Sdf.Path(p) for p in targets])
    _save(stage, path)
    return {"frames": len(w), "vertices": offsets.shape[1], "fps": float(fps), "units": units,
            "blend_shapes": list(names), "prim": "/Face"}
