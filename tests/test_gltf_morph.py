"""The glTF 2.0 morph-target animation (``fxh-data export --format glb``) read back by pygltflib and
trimesh: the frames rebuilt from targets × weights (the accessors decoded here, by the spec) are
the dataset's within the error the export reports (a vertex sequence's basis) or exactly the rig's
(channel data); base normals and per-target normal deltas are area-weighted unit normals as
trimesh computes them. The Khronos validator's run is in tests/test_export.py."""

import json

import numpy as np
import pygltflib
import pytest
import trimesh

from fxh_cli.data import main
from fxh_data.dataset.reader import PreparedDataset

BIWI_TO_GLTF = np.diag([1.0, -1.0, -1.0]) / 1000  # mm in camera axes (y down) → glTF's metres, +Y up, front +Z
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}


def accessor(gltf, blob, index):
    """An accessor's float32/uint32 values, (count, width), from its buffer view (no stride: fxh packs them)."""
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    assert view.byteStride is None and (acc.byteOffset or 0) == 0
    dtype = {pygltflib.FLOAT: "<f4", pygltflib.UNSIGNED_INT: "<u4"}[acc.componentType]
    width = WIDTH[acc.type]
    return np.frombuffer(blob, dtype, acc.count * width, view.byteOffset).reshape(acc.count, width)


def read_morph(path):
    """(base, normals, targets (K, V, 3), normal deltas (K, V, 3), times, weights (T, K), names, faces,
    the sampler) of fxh's morph glb, through pygltflib."""
    gltf = pygltflib.GLTF2().load_binary(str(path))
    blob = gltf.binary_blob()
    prim = gltf.meshes[0].primitives[0]
    base, normals = accessor(gltf, blob, prim.attributes.POSITION), accessor(gltf, blob, prim.attributes.NORMAL)
    targets = np.stack([accessor(gltf, blob, t["POSITION"]) for t in prim.targets])
    normal_deltas = np.stack([accessor(gltf, blob, t["NORMAL"]) for t in prim.targets])
    anim = gltf.animations[0]
    assert len(anim.channels) == 1 and anim.channels[0].target.path == "weights" and anim.channels[0].target.node == 0
    sampler = anim.samplers[anim.channels[0].sampler]
    times = accessor(gltf, blob, sampler.input)[:, 0]
    weights = accessor(gltf, blob, sampler.output).reshape(len(times), len(targets))
    faces = accessor(gltf, blob, prim.indices).reshape(-1, 3)
    return (base, normals, targets, normal_deltas, times, weights, gltf.meshes[0].extras["targetNames"], faces,
            sampler)


def rebuilt(base, targets, weights):
    """(T, V, 3) float64: base + Σ_k w_k · target_k, frame by frame."""
    return np.stack([base.astype(np.float64) + np.tensordot(w.astype(np.float64), targets.astype(np.float64), 1)
                     for w in weights])


def area_weighted_normals(vertices, faces):
    """trimesh's mean of its face normals, each weighted by its face's area."""
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), faces, process=False)
    return trimesh.geometry.mean_vertex_normals(len(vertices), faces, mesh.face_normals * mesh.area_faces[:, None])


def check_basis(path, written, expected, rest):
    """The glb at ``path`` rebuilds ``expected`` (T, V, 3, glTF's space) within the bound and the error
    ``written`` (the --json object) reports; returns the number of targets."""
    base, normals, targets, normal_deltas, times, weights, names, faces, sampler = read_morph(path)
    assert sampler.interpolation == "LINEAR"
    np.testing.assert_array_equal(times, (np.arange(len(expected)) / 25.0).astype(np.float32))
    k = written["targets"]
    # each target's weights span [0, 1] (shape-key sliders' range); at weights 0 the mesh is the base
    np.testing.assert_array_equal(weights.min(0), np.zeros(k))
    np.testing.assert_array_equal(weights.max(0), np.ones(k))
    assert targets.shape == (k, 23370, 3) and weights.shape == (len(expected), k) and len(names) == k
    error = np.linalg.norm(rebuilt(base, targets, weights) - expected, axis=-1)
    assert error.max() <= 4e-4 * np.linalg.norm(np.ptp(rest, 0))  # the stated bound: 0.04 % of the diagonal
    np.testing.assert_allclose([written["max_error"], written["rms_error"]],
                               [error.max(), np.sqrt((error ** 2).mean())], rtol=1e-9)
    assert (written["format"], written["basis"], written["units"]) == ("glb", "basis", "m")
    return k


def test_a_vertex_sequence_is_a_basis_within_its_reported_error(prepared, tmp_path, capsys):
    ds = PreparedDataset(prepared)
    key = ds.keys()[1]
    s = ds[key]
    rest_raw = ds.template(s.subject, raw=True)
    rest = rest_raw @ BIWI_TO_GLTF.T
    # a prediction of three motions (mm, raw) and noise of 0.005 mm, far below the 0.1 mm bound
    rng = np.random.default_rng(7)
    t = np.arange(60) / 25.0
    motions = rng.normal(0, 1.0, (3, 23370, 3))
    raw = (rest_raw + np.einsum("tk,kvx->tvx", np.column_stack([np.sin(2 * np.pi * f * t) for f in (1.3, 2.9, 4.1)]),
                                motions * [[[3.0]], [[1.0]], [[0.5]]]) + rng.normal(0, 0.005, (60, 23370, 3)))
    np.save(tmp_path / "pred.npy", raw.astype(np.float32))
    expected = raw.astype(np.float32) @ BIWI_TO_GLTF.T
    assert main(["export", prepared, "--format", "glb", "--npy", str(tmp_path / "pred.npy"), "--subject", s.subject,
                 "-o", str(tmp_path / "pred.glb"), "--json"]) == 0
    assert check_basis(tmp_path / "pred.glb", json.loads(capsys.readouterr().out), expected, rest) == 3
    # the synthetic corpus' frames are noise about the template: no compact basis, the bound still kept
    sample = ds.to_raw(s.subject, s.vertices) @ BIWI_TO_GLTF.T
    assert main(["export", prepared, "--format", "glb", "--key", key, "-o", str(tmp_path / "seq.glb"), "--json"]) == 0
    check_basis(tmp_path / "seq.glb", json.loads(capsys.readouterr().out), sample, rest)
    assert main(["export", prepared, "--format", "glb", "--npy", str(tmp_path / "pred.npy"), "--subject", s.subject,
                 "-o", str(tmp_path / "two"), "--targets", "2"]) == 0
    line = capsys.readouterr().out.strip()
    base, _, targets, _, _, weights, _, _, _ = read_morph(tmp_path / "two.glb")
    error = np.linalg.norm(rebuilt(base, targets, weights) - expected, axis=-1)
    assert len(targets) == 2 and error.max() > 1e-3  # the third motion (0.5 mm about each axis) left out
    assert line == (f"wrote {tmp_path / 'two.glb'} (60 frames at 25 fps, 23370 vertices, 2 morph targets: a basis of "
                    f"the sequence, reconstruction error max {error.max():.3g}, RMS {np.sqrt((error ** 2).mean()):.3g} "
                    "m; axes glTF's: +Y up, the face looking along +Z)")


def test_the_normals_are_area_weighted_unit_normals_of_base_and_targets(prepared, tmp_path):
    ds = PreparedDataset(prepared)
    key = ds.keys()[0]
    out = tmp_path / "n.glb"
    assert main(["export", prepared, "--format", "glb", "--key", key, "-o", str(out), "--targets", "3"]) == 0
    base, normals, targets, normal_deltas, *_ = read_morph(out)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(normals, area_weighted_normals(base, ds.faces), atol=1e-6)
    for delta, normal_delta in zip(targets, normal_deltas, strict=True):
        moved = area_weighted_normals(base.astype(np.float64) + delta, ds.faces)
        np.testing.assert_allclose(normals + normal_delta, moved, atol=2e-6)
    scene = trimesh.load(str(out), force="scene", process=False)
    mesh = next(iter(scene.geometry.values()))
    np.testing.assert_array_equal(mesh.vertices, base)  # trimesh reads the same base and normals
    np.testing.assert_allclose(mesh.vertex_normals, normals, atol=1e-7)


def test_channel_data_is_one_target_per_channel_exactly(tmp_path):
    from kit import obj_bytes

    from fxh_data.exports.gltf import channels, morph_glb_bytes
    from fxh_data.motion.rig import load_rig

    grid = np.stack(np.meshgrid(np.arange(6.0), np.arange(5.0)), -1).reshape(-1, 2) * 0.01
    neutral = np.column_stack([grid, np.zeros(len(grid))])  # a synthetic rig: a sheet of 30 vertices facing +Z
    faces = np.array([[r * 6 + c, r * 6 + c + 1, (r + 1) * 6 + c + 1] for r in range(4) for c in range(5)]
                     + [[r * 6 + c, (r + 1) * 6 + c + 1, (r + 1) * 6 + c] for r in range(4) for c in range(5)])
    names = ("jawOpen", "eyeBlink_L", "mouthSmile_L", "browDown_R")
    folder = tmp_path / "rig"  # ICT-FaceKit's layout, read by fxh's load_rig
    folder.mkdir()
    (folder / "generic_neutral_mesh.obj").write_bytes(obj_bytes(neutral, faces))
    for name, delta in zip(names, np.random.default_rng(3).normal(0, 0.002, (4, 30, 3)), strict=True):
        (folder / f"{name}.obj").write_bytes(obj_bytes(neutral + delta, faces))
    (folder / "vertex_indices.json").write_text(json.dumps({"expressions": list(names)}))
    rig = load_rig(str(folder))
    weights = np.random.default_rng(4).random((9, 4)).astype(np.float32)
    out = tmp_path / "rig.glb"
    out.write_bytes(morph_glb_bytes(channels(rig.neutral, rig.deltas, weights, rig.names), rig.faces, 30.0))
    base, normals, targets, normal_deltas, times, got, target_names, got_faces, sampler = read_morph(out)
    assert target_names == list(names) and sampler.interpolation == "LINEAR"
    np.testing.assert_array_equal(base, rig.neutral)
    np.testing.assert_array_equal(targets, rig.deltas)
    np.testing.assert_array_equal(got, weights)
    np.testing.assert_array_equal(got_faces, rig.faces)
    np.testing.assert_array_equal(times, (np.arange(9) / 30.0).astype(np.float32))
    np.testing.assert_allclose(rebuilt(base, targets, got), rig.decode(weights), rtol=0, atol=2 ** -23 * 0.1)
    np.testing.assert_allclose(normals, area_weighted_normals(rig.neutral, rig.faces), atol=1e-6)
    np.testing.assert_allclose(normals[0], [0, 0, 1], atol=1e-7)  # the sheet faces +Z, counter-clockwise
    again = load_rig(str(out))  # and a rig again: the glTF form load_rig reads
    assert again.names == names
    np.testing.assert_array_equal(again.deltas, rig.deltas)


@pytest.mark.parametrize("targets", ["0", "100000"])
def test_a_target_count_outside_the_sequence_is_one_line(prepared, tmp_path, capsys, targets):
    key = PreparedDataset(prepared).keys()[0]
    frames = len(PreparedDataset(prepared)[key].vertices)
    assert main(["export", prepared, "--format", "glb", "--key", key, "-o", str(tmp_path / "x.glb"),
                 "--targets", targets]) == 2
    assert capsys.readouterr().err == (f"fxh-data export: error: --targets {targets}: a sequence of {frames} frames "
                                       f"of 23370 vertices has 1 to {frames} targets\n")
    assert not (tmp_path / "x.glb").exists()
