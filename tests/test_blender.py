"""Blender (headless, when installed) opens fxh's exports with the README's settings: the OBJ rest
mesh with the documented import axes plus the point cache through the Mesh Cache modifier
(Frame Start 1), and the VAT companion glb through Blender's glTF importer. Vertex positions are
compared with the corpus' own frames (the .vl files in the archives, VOCASET's data_verts.npy),
and the face must stand upright in Blender's Z-up world, looking along −Y (its front view)."""

import io
import json
import os
import shutil
import struct
import subprocess
import tarfile

import numpy as np
import pytest
from conftest import corpus_archives

from fxh_cli.data import main
from fxh_data.assets import biwi_region

BLENDER = shutil.which("blender")
pytestmark = pytest.mark.skipif(BLENDER is None, reason="blender is not installed (Debian: apt-get install blender)")

# The README's import settings, written out here rather than taken from fxh.
DOCUMENTED_AXES = {"biwi": {"forward": "Z", "up": "-Y"}, "vocaset": {"forward": "-Z", "up": "Y"}}
FRAME_START = 1
TOLERANCE = {"biwi": 1e-4, "vocaset": 1e-7}  # 1e-4 mm in each corpus' raw units (BIWI mm, VOCASET m)
MM_PER_UNIT = {"biwi": 1.0, "vocaset": 1000.0}

IN_BLENDER = r'''
import json, sys
from array import array

import bpy

AXES = {"X": "X", "Y": "Y", "Z": "Z", "-X": "NEGATIVE_X", "-Y": "NEGATIVE_Y", "-Z": "NEGATIVE_Z"}


def dump(collection, attr, width, path):
    values = array("f", [0.0]) * (len(collection) * width)
    collection.foreach_get(attr, values)
    with open(path, "wb") as f:
        values.tofile(f)


def evaluated(ob, prefix):
    """The evaluated mesh's vertices, polygon normals and areas (object space), and the object's matrix."""
    ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    for attr, coll, width in (("co", mesh.vertices, 3), ("normal", mesh.polygons, 3), ("area", mesh.polygons, 1)):
        dump(coll, attr, width, f"{prefix}_{attr}.f32")
    ev.to_mesh_clear()
    with open(prefix + "_matrix.json", "w") as f:
        json.dump([list(row) for row in ob.matrix_world], f)


job = json.load(open(sys.argv[sys.argv.index("--") + 1]))
for case in job:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    if "glb" in case:
        # import_shading SMOOTH: Blender 3.4's default (NORMALS) uses np.bool, gone from Debian's numpy
        bpy.ops.import_scene.gltf(filepath=case["glb"], import_shading="SMOOTH")
        evaluated(bpy.context.selected_objects[0], case["out"])
        continue
    scene.render.fps = case["fps"]
    bpy.ops.wm.obj_import(filepath=case["obj"], forward_axis=AXES[case["forward"]], up_axis=AXES[case["up"]])
    ob = bpy.context.selected_objects[0]
    dump(ob.data.vertices, "co", 3, case["out"] + "_rest.f32")
    cache = ob.modifiers.new("cache", "MESH_CACHE")
    cache.cache_format = case["format"]
    cache.filepath = case["cache"]
    cache.frame_start = case["frame_start"]
    for frame in case["scene_frames"]:
        scene.frame_set(frame)
        evaluated(ob, f"{case['out']}_{frame}")
'''


def run_blender(tmp_path, cases: list[dict]) -> None:
    script, job = tmp_path / "in_blender.py", tmp_path / "job.json"
    script.write_text(IN_BLENDER)
    job.write_text(json.dumps(cases))
    r = subprocess.run([BLENDER, "-b", "-noaudio", "--factory-startup", "--python-exit-code", "1",
                        "--python", str(script), "--", str(job)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]


def read_evaluated(prefix: str) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices (V, 3) float64 and the area-weighted mean normal (3,), unit length."""
    matrix = np.array(json.load(open(prefix + "_matrix.json")))
    co = np.fromfile(prefix + "_co.f32", np.float32).reshape(-1, 3).astype(np.float64)
    normals = np.fromfile(prefix + "_normal.f32", np.float32).reshape(-1, 3)
    area = np.fromfile(prefix + "_area.f32", np.float32)
    normal = matrix[:3, :3] @ (normals * area[:, None]).sum(0)
    return co @ matrix[:3, :3].T + matrix[:3, 3], normal / np.linalg.norm(normal)


def vl_frames(corpus: str, subject: str, seq: str) -> np.ndarray:
    """(T, V, 3) float32: the sequence's .vl frames read out of the corpus' archives with struct."""
    for archive in corpus_archives(corpus):
        with tarfile.open(archive) as outer:
            name = f"faces/{subject}/{seq}.tar"
            if name not in outer.getnames():
                continue
            with tarfile.open(fileobj=io.BytesIO(outer.extractfile(name).read())) as inner:
                frames = {}
                for m in inner.getmembers():
                    if m.name.endswith(".vl"):
                        data = inner.extractfile(m).read()
                        n = struct.unpack("<I", data[:4])[0]
                        frames[int(m.name.rsplit("_", 1)[1][:-3])] = np.frombuffer(data, "<f4", 3 * n, 4).reshape(n, 3)
            return np.stack([frames[k] for k in sorted(frames)])
    raise AssertionError(f"no faces/{subject}/{seq}.tar in {corpus}")


@pytest.fixture(scope="module")
def vocaset(tmp_path_factory):
    from kit import write_vocaset

    from fxh_data.prepare.pipeline import PrepareOptions, prepare

    folder = str(tmp_path_factory.mktemp("vocaset"))
    subject = "FaceTalk_170728_03272_TA"
    data = write_vocaset(folder, {(subject, "sentence01"): (20, 0.4)})
    out = os.path.join(str(tmp_path_factory.mktemp("prepared_voca")), "ds")
    prepare([folder], out, PrepareOptions(corpus="vocaset", progress=False))
    rows = [data["index"][subject]["sentence01"][f] for f in range(1, 21, 2)]  # 60 → 30 fps: every 2nd frame
    return out, f"{subject}_01", data["verts"][rows]


def export_cache(dataset, key, fmt, path, capsys) -> dict:
    capsys.readouterr()
    assert main(["export", dataset, "--format", fmt, "--key", key, "-o", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_point_caches_play_upright_from_scene_frame_1(prepared, tiny_corpus, vocaset, tmp_path, capsys):
    from fxh_data.dataset.reader import PreparedDataset

    voca_dataset, voca_key, voca_frames = vocaset
    sources = {"biwi": (prepared, "F1_41", vl_frames(tiny_corpus, "F1", "e01"), 25),
               "vocaset": (voca_dataset, voca_key, voca_frames, 30)}
    cases, truth = [], {}
    for corpus, (dataset, key, frames, fps) in sources.items():
        for fmt in ("pc2", "mdd") if corpus == "biwi" else ("pc2",):
            written = export_cache(dataset, key, fmt, tmp_path / f"{corpus}_{fmt}.{fmt}", capsys)
            assert written["blender"] == {**DOCUMENTED_AXES[corpus], "frame_start": FRAME_START}  # what it prints
            t = written["frames"]  # min(scan, audio) frames
            assert 4 <= t <= len(frames) and written["fps"] == fps
            cases.append({"obj": written["rest_mesh"], "cache": written["cache"], "format": fmt.upper(), "fps": fps,
                          **DOCUMENTED_AXES[corpus], "frame_start": FRAME_START, "scene_frames": [1, 2, t // 2, t],
                          "out": str(tmp_path / f"{corpus}_{fmt}")})
            truth[cases[-1]["out"]] = (corpus, frames, dataset, key)
    run_blender(tmp_path, cases)

    deviation = {}
    for case in cases:
        corpus, frames, dataset, key = truth[case["out"]]
        tol = TOLERANCE[corpus]
        ds = PreparedDataset(dataset)
        rest = np.fromfile(case["out"] + "_rest.f32", np.float32).reshape(-1, 3)
        # the OBJ's vertex order and values (6 decimals) survive the import
        np.testing.assert_allclose(rest, ds.template(ds[key].subject, raw=True), rtol=2 ** -23, atol=5e-7 + 1e-12)
        for frame in case["scene_frames"]:
            world, normal = read_evaluated(f"{case['out']}_{frame}")
            gt = frames[frame - FRAME_START].astype(np.float64)
            # Blender's world: forward axis → +Y, up → +Z: BIWI (x, y, z) → (x, z, −y), FLAME → (x, −z, y)
            expected = gt[:, [0, 2, 1]] * ([1, 1, -1] if corpus == "biwi" else [1, -1, 1])
            err = np.abs(world - expected).max()
            deviation[(corpus, case["format"], frame)] = err * MM_PER_UNIT[corpus]
            assert err <= tol, (case["format"], corpus, frame, err)
            if frame > FRAME_START:  # consecutive frames differ far beyond the tolerance: a frame shift shows
                assert np.abs(frames[frame - FRAME_START] - frames[frame - FRAME_START - 1]).max() > 100 * tol
            if corpus == "biwi":  # upright: forehead above the lips, the face towards Blender's front view
                up = world[biwi_region("fdd")].mean(0) - world[biwi_region("lve")].mean(0)
                assert up[2] / np.linalg.norm(up) > 0.95 and normal[1] < -0.95, (up, normal)
    for corpus in sources:
        print(f"{corpus}: max deviation from the corpus' frames in Blender",
              max(d for (c, _, _), d in deviation.items() if c == corpus), "mm")


@pytest.fixture
def blender_gltf():
    """Blender's glTF importer needs numpy in Blender's Python, which Debian's blender does not pull in."""
    r = subprocess.run([BLENDER, "-b", "-noaudio", "--factory-startup", "--python-exit-code", "1",
                        "--python-expr", "import numpy"], capture_output=True, timeout=120)
    if r.returncode:
        pytest.skip("Blender's Python has no numpy for its glTF importer (Debian: apt-get install python3-numpy)")


def test_vat_mesh_imports_in_metres_upright(prepared, tmp_path, blender_gltf):
    from fxh_data.dataset.reader import PreparedDataset

    ds = PreparedDataset(prepared)
    assert main(["export", prepared, "--format", "exr", "--key", "F1_41", "-o", str(tmp_path / "vat.exr")]) == 0
    run_blender(tmp_path, [{"glb": str(tmp_path / "vat.glb"), "out": str(tmp_path / "glb")}])
    world, normal = read_evaluated(str(tmp_path / "glb"))
    rest_mm = ds.template("F1", raw=True)
    expected = rest_mm[:, [0, 2, 1]] * [1, 1, -1] / 1000  # the OBJ route's placement, in metres
    np.testing.assert_allclose(world, expected, rtol=2 ** -22, atol=1e-9)
    assert 0.1 < np.ptp(world[:, 2]) < 0.3  # a face about 18 cm tall, not 180 m
    up = world[biwi_region("fdd")].mean(0) - world[biwi_region("lve")].mean(0)
    assert up[2] / np.linalg.norm(up) > 0.95 and normal[1] < -0.95


VAT_IN_BLENDER = r'''
import json, sys
from array import array

import bpy

job = json.load(open(sys.argv[sys.argv.index("--") + 1]))
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=job["glb"], import_shading="SMOOTH")  # the default (NORMALS) needs np.bool
me = bpy.context.selected_objects[0].data
uv = array("f", [0.0]) * (2 * len(me.loops))
me.uv_layers[1].data.foreach_get("uv", uv)  # TEXCOORD_1, as Blender's glTF importer stores it
corner = array("i", [0]) * len(me.loops)
me.loops.foreach_get("vertex_index", corner)
lookup = [None] * len(me.vertices)
for loop, vertex in enumerate(corner):
    lookup[vertex] = (uv[2 * loop], uv[2 * loop + 1])
image = bpy.data.images.load(job["exr"])  # Blender's own EXR reader; pixels bottom row first, RGBA
w, h = image.size
pixels = array("f", [0.0]) * (w * h * image.channels)
image.pixels.foreach_get(pixels)
for t in job["frames"]:
    out = array("f")
    for u, v in lookup:
        col, row = int(u * w), int((v + job["sign"] * t * job["step"]) * h)  # Blender's texel at (u, v)
        k = (row * w + col) * image.channels
        out.extend(pixels[k:k + 3])
    with open(f"{job['out']}_{t}.f32", "wb") as f:
        out.tofile(f)
'''


def test_the_vat_lookup_with_blenders_sign_finds_each_vertex_in_blender(prepared, tmp_path, blender_gltf):
    """Blender's glTF importer and EXR reader: frame t at Blender's UV − t·R/H (the sidecar's
    ``frame_v_sign["blender"]``), every vertex's offset exactly (float pixels)."""
    from fxh_data.dataset.reader import PreparedDataset

    ds = PreparedDataset(prepared)
    s = ds["F1_41"]
    biwi_to_gltf = np.diag([1.0, -1.0, -1.0]) / 1000
    expected = ((ds.to_raw("F1", s.vertices) - ds.template("F1", raw=True)) @ biwi_to_gltf.T).astype(np.float32)
    assert main(["export", prepared, "--format", "exr", "--key", "F1_41", "-o", str(tmp_path / "vat.exr"),
                 "--float32"]) == 0
    meta = json.load(open(tmp_path / "vat.json"))
    frames = [0, 1, len(expected) - 1]
    job = {"glb": str(tmp_path / "vat.glb"), "exr": str(tmp_path / "vat.exr"), "out": str(tmp_path / "texel"),
           "sign": meta["frame_v_sign"]["blender"], "step": meta["frame_v_step"], "frames": frames}
    (tmp_path / "vat_in_blender.py").write_text(VAT_IN_BLENDER)
    (tmp_path / "job.json").write_text(json.dumps(job))
    r = subprocess.run([BLENDER, "-b", "-noaudio", "--factory-startup", "--python-exit-code", "1", "--python",
                        str(tmp_path / "vat_in_blender.py"), "--", str(tmp_path / "job.json")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert meta["frame_v_sign"]["blender"] == -1
    for t in frames:
        np.testing.assert_array_equal(np.fromfile(tmp_path / f"texel_{t}.f32", np.float32).reshape(-1, 3),
                                      expected[t])


MORPH_IN_BLENDER = r'''
import json, sys
from array import array

import bpy

job = json.load(open(sys.argv[sys.argv.index("--") + 1]))
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.context.scene.render.fps = job["fps"]  # the importer keys glTF time s at frame s·fps
bpy.ops.import_scene.gltf(filepath=job["glb"], import_shading="SMOOTH")  # the default (NORMALS) needs np.bool
ob = bpy.context.selected_objects[0]
keys = ob.data.shape_keys.key_blocks
with open(job["out"] + "_keys.json", "w") as f:
    json.dump([[k.name, k.slider_min, k.slider_max] for k in keys], f)
for frame in job["frames"]:
    bpy.context.scene.frame_set(frame)
    ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    co = array("f", [0.0]) * (3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    with open(f"{job['out']}_{frame}.f32", "wb") as f:
        co.tofile(f)
    ev.to_mesh_clear()
'''


def test_the_morph_target_animation_plays_in_blender(prepared, tmp_path, blender_gltf):
    """Blender's glTF importer: one shape key per target, named as the file names them, and the
    evaluated mesh at scene frame t (scene at the dataset's fps) is the export's frame t, rebuilt
    here from its targets and weights read by the glTF spec."""
    import pygltflib

    assert main(["export", prepared, "--format", "glb", "--key", "F1_41", "-o", str(tmp_path / "m.glb"),
                 "--targets", "4"]) == 0
    gltf = pygltflib.GLTF2().load_binary(str(tmp_path / "m.glb"))
    blob = gltf.binary_blob()

    def values(index, width):
        acc = gltf.accessors[index]
        return np.frombuffer(blob, "<f4", acc.count * width, gltf.bufferViews[acc.bufferView].byteOffset).reshape(
            acc.count, width).astype(np.float64)

    prim = gltf.meshes[0].primitives[0]
    base = values(prim.attributes.POSITION, 3)
    targets = np.stack([values(t["POSITION"], 3) for t in prim.targets])
    weights = values(gltf.animations[0].samplers[0].output, 1).reshape(-1, 4)
    frames = [0, 1, len(weights) - 1]
    job = {"glb": str(tmp_path / "m.glb"), "fps": 25, "frames": frames, "out": str(tmp_path / "b")}
    (tmp_path / "morph_in_blender.py").write_text(MORPH_IN_BLENDER)
    (tmp_path / "job.json").write_text(json.dumps(job))
    r = subprocess.run([BLENDER, "-b", "-noaudio", "--factory-startup", "--python-exit-code", "1", "--python",
                        str(tmp_path / "morph_in_blender.py"), "--", str(tmp_path / "job.json")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    keys = json.load(open(tmp_path / "b_keys.json"))
    assert [k[0] for k in keys] == ["Basis"] + gltf.meshes[0].extras["targetNames"]
    assert all(k[1:] == [0.0, 1.0] for k in keys)  # the weights' range: nothing clamped
    for t in frames:
        co = np.fromfile(tmp_path / f"b_{t}.f32", np.float32).reshape(-1, 3).astype(np.float64)
        in_gltf = co[:, [0, 2, 1]] * [1, 1, -1]  # Blender's Z-up (x, −z, y) back to glTF's axes
        np.testing.assert_allclose(in_gltf, base + np.tensordot(weights[t], targets, 1), rtol=0, atol=1e-7)
