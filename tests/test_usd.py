"""The USD export (``fxh-data export --format usd``) read back by usd-core (``pxr``): the stage's
rate and units metadata, the mesh's triangles, its points at every time code equal to fxh's frames
(float32, exactly), UsdSkel's blend shapes (names, weights at every time code, offsets, and the
points UsdSkel itself poses from them), and USD's own validators finding nothing."""

import json

import numpy as np
import pytest

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset

Usd = pytest.importorskip("pxr.Usd", reason="usd-core is not installed (pip install 'fxh[usd]')")
from pxr import UsdGeom, UsdSkel, UsdValidation, Vt  # noqa: E402

BIWI_TO_GLTF = np.diag([1.0, -1.0, -1.0]) / 1000  # mm in camera axes (y down) → glTF's metres, +Y up, front +Z


UNDECLARED = ["MissingMetersPerUnitMetadata", "MissingUpAxisMetadata"]  # what USD says of a stage of unknown units


def validation_errors(stage):
    """The names of every registered USD validator's findings on ``stage``, sorted."""
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    return sorted(e.GetName() for e in UsdValidation.ValidationContext(validators).Validate(stage))


def test_a_sequence_is_a_mesh_with_its_points_at_every_time_code(prepared, tmp_path, capsys):
    ds = PreparedDataset(prepared)
    key = ds.keys()[2]
    s = ds[key]
    expected = (ds.to_raw(s.subject, s.vertices) @ BIWI_TO_GLTF.T).astype(np.float32)
    out = tmp_path / "seq.usd"
    assert main(["export", prepared, "--format", "usd", "--key", key, "-o", str(out), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert written == {"format": "usd", "stage": str(out), "prim": "/Face", "frames": len(expected),
                       "vertices": 23370, "fps": 25.0, "units": "m",
                       "axes": "glTF's: +Y up, the face looking along +Z", "blend_shapes": []}
    assert open(out, "rb").read(8) == b"PXR-USDC"  # the binary crate
    stage = Usd.Stage.Open(str(out))
    assert (stage.GetTimeCodesPerSecond(), stage.GetFramesPerSecond()) == (25.0, 25.0)
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, len(expected) - 1.0)
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    mesh = UsdGeom.Mesh(stage.GetDefaultPrim())
    assert mesh and stage.GetDefaultPrim().GetPath() == "/Face"
    np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), ds.faces)
    assert set(np.asarray(mesh.GetFaceVertexCountsAttr().Get())) == {3}
    assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
    points = mesh.GetPointsAttr()
    assert points.GetTimeSamples() == list(range(len(expected)))
    for t, frame in enumerate(expected):
        np.testing.assert_array_equal(np.asarray(points.Get(t)), frame)
        np.testing.assert_array_equal(np.asarray(mesh.GetExtentAttr().Get(t)), [frame.min(0), frame.max(0)])
    rest = ds.template(s.subject, raw=True) @ BIWI_TO_GLTF.T
    np.testing.assert_array_equal(np.asarray(points.Get(Usd.TimeCode.Default())), rest.astype(np.float32))
    assert validation_errors(stage) == []


def test_a_prediction_is_written_as_it_is(prepared, tmp_path, capsys):
    ds = PreparedDataset(prepared)
    rest = ds.template("F3", raw=True)
    pred = (rest + np.random.default_rng(0).normal(0, 2.0, (5, 23370, 3))).astype(np.float32)
    np.save(tmp_path / "pred.npy", pred)
    assert main(["export", prepared, "--format", "usd", "--npy", str(tmp_path / "pred.npy"), "--subject", "F3",
                 "-o", str(tmp_path / "pred")]) == 0
    assert capsys.readouterr().out == (
        f"wrote {tmp_path / 'pred.usd'} (/Face: 5 frames of 23370 vertices, time-sampled points, 25 time codes a "
        "second, units m; axes glTF's: +Y up, the face looking along +Z)\n")
    stage = Usd.Stage.Open(str(tmp_path / "pred.usd"))  # held: a prim outlives no stage
    points = UsdGeom.Mesh(stage.GetDefaultPrim()).GetPointsAttr()
    for t in range(5):
        np.testing.assert_array_equal(np.asarray(points.Get(t)), (pred[t] @ BIWI_TO_GLTF.T).astype(np.float32))


def sheet():
    """A 6 × 5 sheet of vertices 10 mm apart, and its triangles (counter-clockwise seen from +Z)."""
    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0)), -1).reshape(-1, 2) * 10
    faces = np.array([[r * 6 + c, r * 6 + c + 1, (r + 1) * 6 + c + 1] for r in range(4) for c in range(5)]
                     + [[r * 6 + c, (r + 1) * 6 + c + 1, (r + 1) * 6 + c] for r in range(4) for c in range(5)])
    return np.column_stack([grid, np.zeros(len(grid))]), faces


def ict_rig(folder, names):
    """A synthetic rig in ICT-FaceKit's folder layout (generic_neutral_mesh.obj, one OBJ per channel,
    vertex_indices.json listing them), read back by fxh's load_rig."""
    from kit import obj_bytes

    from fxh_data.motion.rig import load_rig

    neutral, faces = sheet()
    deltas = np.random.default_rng(5).normal(0, 2.0, (len(names), len(neutral), 3))
    folder.mkdir()
    (folder / "generic_neutral_mesh.obj").write_bytes(obj_bytes(neutral, faces))
    for name, delta in zip(names, deltas, strict=True):
        (folder / f"{name}.obj").write_bytes(obj_bytes(neutral + delta, faces))
    (folder / "vertex_indices.json").write_text(json.dumps({"expressions": list(names)}))
    return load_rig(str(folder))


def test_channel_data_is_usdskel_blend_shapes_posed_by_usdskel(tmp_path):
    from fxh_data.exports.usd import write_usd_blend_shapes

    names = ("jawOpen", "eyeBlink_L", "mouth.Smile", "mouth Smile")  # the last two: one valid prim name twice
    rig = ict_rig(tmp_path / "rig", names)
    weights = np.random.default_rng(6).random((7, 4)).astype(np.float32)
    out = tmp_path / "rig.usd"
    meta = write_usd_blend_shapes(str(out), rig.neutral, rig.deltas, rig.names, weights, rig.faces, 30.0, None)
    assert meta["blend_shapes"] == list(names) and meta["units"] == "raw units"
    stage = Usd.Stage.Open(str(out))
    assert stage.GetTimeCodesPerSecond() == 30.0 and not stage.HasAuthoredMetadata("metersPerUnit")
    root = UsdSkel.Root(stage.GetDefaultPrim())
    assert root
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath("/Face/Skeleton"))
    anim_query = cache.GetSkelQuery(skeleton).GetAnimQuery()
    assert list(anim_query.GetBlendShapeOrder()) == list(names)
    mesh_prim = stage.GetPrimAtPath("/Face/Mesh")
    np.testing.assert_array_equal(np.asarray(UsdGeom.Mesh(mesh_prim).GetFaceVertexIndicesAttr().Get()).reshape(-1, 3),
                                  rig.faces)
    skinning = cache.GetSkinningQuery(mesh_prim)
    assert list(skinning.GetBlendShapeOrder()) == list(names)
    binding = UsdSkel.BindingAPI(mesh_prim)
    shapes = UsdSkel.BlendShapeQuery(binding)
    assert [str(p.name) for p in binding.GetBlendShapeTargetsRel().GetTargets()] == [
        "jawOpen", "eyeBlink_L", "mouth_Smile", "mouth_Smile_2"]
    for i in range(4):
        np.testing.assert_array_equal(np.asarray(shapes.GetBlendShape(i).GetOffsetsAttr().Get()), rig.deltas[i])
    points = UsdGeom.Mesh(mesh_prim).GetPointsAttr().Get()
    np.testing.assert_array_equal(np.asarray(points), rig.neutral)
    point_indices, sub_offsets = shapes.ComputeBlendShapePointIndices(), shapes.ComputeSubShapePointOffsets()
    decoded = rig.decode(weights)  # fxh's frames of these weights
    for t in range(7):
        w = anim_query.ComputeBlendShapeWeights(t)
        np.testing.assert_array_equal(np.asarray(w), weights[t])
        sub_weights, shape_index, sub_index = shapes.ComputeSubShapeWeights(skinning.GetBlendShapeMapper().Remap(w))
        posed = Vt.Vec3fArray(points)
        assert shapes.ComputeDeformedPoints(sub_weights, shape_index, sub_index, point_indices, sub_offsets, posed)
        np.testing.assert_allclose(np.asarray(posed), decoded[t], rtol=0, atol=2 ** -23 * 64)  # float32 at 64 mm
    assert validation_errors(stage) == UNDECLARED  # a rig's units and axes are its own, not known to fxh


def test_a_rig_for_vertex_data_is_one_line(prepared, tmp_path, capsys):
    rig = ict_rig(tmp_path / "rig", ("jawOpen",))
    assert main(["export", prepared, "--format", "usd", "--key", "F1_41", "--rig", rig.source,
                 "-o", str(tmp_path / "x.usd")]) == 2
    assert capsys.readouterr().err == (f"fxh-data export: error: --rig: {prepared} holds vertices, not weights: its "
                                       "frames are written as they are\n")
    assert not (tmp_path / "x.usd").exists()


def test_unknown_axes_keep_the_raw_coordinates_and_author_no_units(tmp_path):
    from fxh_data.exports.usd import write_usd_points

    neutral, faces = sheet()
    frames = neutral + np.random.default_rng(1).normal(0, 1, (3, len(neutral), 3))
    write_usd_points(str(tmp_path / "raw.usd"), frames, neutral, faces, 24.0, None)
    stage = Usd.Stage.Open(str(tmp_path / "raw.usd"))
    layer = stage.GetRootLayer()
    assert not stage.HasAuthoredMetadata("upAxis") and not stage.HasAuthoredMetadata("metersPerUnit")
    assert layer.customLayerData["fxh:units"] == "raw units" and validation_errors(stage) == UNDECLARED
    points = UsdGeom.Mesh(stage.GetDefaultPrim()).GetPointsAttr()
    for t in range(3):
        np.testing.assert_array_equal(np.asarray(points.Get(t)), frames[t].astype(np.float32))
