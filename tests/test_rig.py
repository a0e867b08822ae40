"""Rigs (fxh_data.motion.rig): each form read from a file written in its real structure, by the
tests (synthetic rigs: random neutral and deltas, no real rig is shipped), equal to the arrays
written; hostile variants refused in one line naming the file."""

import json
import os

import numpy as np
import pygltflib
import pytest

from fxh_data.errors import InputError
from fxh_data.motion.rig import load_rig
from tests.kit import obj_bytes, small_face

NAMES = ("jawOpen", "mouthSmile_L", "mouthSmile_R", "eyeBlink_L", "browInnerUp_L")  # ICT-FaceKit's style


def synthetic_rig(seed=0, c=5, v=30):
    """A synthetic rig: the kit's small face (mm-like) as neutral, random float32 deltas (C, V, 3)."""
    neutral, faces = small_face(seed, v)
    neutral = neutral.astype(np.float32)
    deltas = np.random.default_rng(seed + 1).normal(0, 2.0, (c, v, 3)).astype(np.float32)
    return neutral, deltas, faces


def write_ict(folder, names=NAMES, neutral=None, deltas=None, faces=None, config=True):
    """ICT-FaceKit's FaceXModel/ layout: generic_neutral_mesh.obj, <expression>.obj each (with vt/vn
    and faces, as ICT's are), vertex_indices.json listing the expressions, an identity shape beside them."""
    if neutral is None:
        neutral, deltas, faces = synthetic_rig(c=len(names))
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "generic_neutral_mesh.obj"), "wb") as f:
        f.write(obj_bytes(neutral, faces))
    for name, delta in zip(names, deltas, strict=True):
        with open(os.path.join(folder, f"{name}.obj"), "wb") as f:
            f.write(obj_bytes(neutral.astype(np.float64) + delta, faces))
    with open(os.path.join(folder, "identity000.obj"), "wb") as f:
        f.write(obj_bytes(neutral * 1.1, faces))
    if config:
        with open(os.path.join(folder, "vertex_indices.json"), "w") as f:
            json.dump({"expressions": list(names), "fitting_expressions": list(names), "idx_to_fitting_verts": [0]}, f)
    return neutral, deltas, faces


def write_a2f(path, names=NAMES, neutral=None, deltas=None, with_neutral_name=True, **extra):
    """Audio2Face-3D's bs_skin.npz as docs/preparing_animation_data.md's script saves it (np.savez)."""
    if neutral is None:
        neutral, deltas, _ = synthetic_rig(c=len(names))
    arrays = {n: d for n, d in zip(names, deltas, strict=True)}
    pose_names = (["neutral"] if with_neutral_name else []) + list(names)
    arrays.update(poseNames=pose_names, neutral=neutral, frontalMask=np.arange(0, len(neutral), 2, dtype=np.int32),
                  rig_version="1.0")
    arrays.update(extra)
    np.savez(path, **arrays)
    return neutral, deltas


def gltf_document(neutral, deltas, faces, names, glb=True):
    """A glTF 2.0 of one mesh with morph targets, written with pygltflib (an independent writer):
    POSITION, indices, one POSITION displacement per target, extras.targetNames."""
    blobs = [np.ascontiguousarray(faces, np.uint32).tobytes(), neutral.astype(np.float32).tobytes()]
    blobs += [d.astype(np.float32).tobytes() for d in deltas]
    views, offset = [], 0
    for b in blobs:
        views.append(pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=len(b)))
        offset += len(b)
    accessors = [pygltflib.Accessor(bufferView=0, componentType=pygltflib.UNSIGNED_INT, count=faces.size,
                                    type=pygltflib.SCALAR)]
    accessors += [pygltflib.Accessor(bufferView=i + 1, componentType=pygltflib.FLOAT, count=len(neutral),
                                     type=pygltflib.VEC3) for i in range(len(blobs) - 1)]
    targets = [pygltflib.Attributes(POSITION=i + 2) for i in range(len(deltas))]
    primitive = pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=1), indices=0, targets=targets)
    doc = pygltflib.GLTF2(scene=0, scenes=[pygltflib.Scene(nodes=[0])], nodes=[pygltflib.Node(mesh=0)],
                          meshes=[pygltflib.Mesh(primitives=[primitive], extras={"targetNames": list(names)})],
                          accessors=accessors, bufferViews=views, buffers=[pygltflib.Buffer(byteLength=offset)])
    data = b"".join(blobs)
    if glb:
        doc.set_binary_blob(data)
    else:
        doc.buffers[0].uri = "data:application/octet-stream;base64," + __import__("base64").b64encode(data).decode()
    return doc


def test_ict_folder_reads_as_written(tmp_path):
    neutral, deltas, faces = write_ict(str(tmp_path / "FaceXModel"))
    rig = load_rig(str(tmp_path / "FaceXModel"))
    assert rig.names == NAMES  # the config's order; identity000.obj is no channel
    np.testing.assert_array_equal(rig.neutral, neutral)
    np.testing.assert_allclose(rig.deltas, deltas, rtol=0, atol=2e-6)  # target − neutral, each read as written
    np.testing.assert_array_equal(rig.faces, faces)
    assert rig.deltas.dtype == np.float32 and rig.neutral.dtype == np.float32 and len(rig.sha256) == 64


def test_folder_without_config_takes_every_other_obj_sorted(tmp_path):
    folder = tmp_path / "rig"
    neutral, deltas, faces = synthetic_rig(c=2)
    folder.mkdir()
    (folder / "neutral.obj").write_bytes(obj_bytes(neutral, faces))
    (folder / "b.obj").write_bytes(obj_bytes(neutral.astype(np.float64) + deltas[1], faces))
    (folder / "a.obj").write_bytes(obj_bytes(neutral.astype(np.float64) + deltas[0], faces))
    rig = load_rig(str(folder))
    assert rig.names == ("a", "b")
    np.testing.assert_allclose(rig.deltas, deltas, rtol=0, atol=2e-6)


def test_folder_sha256_follows_every_file_read(tmp_path):
    write_ict(str(tmp_path / "r"))
    first = load_rig(str(tmp_path / "r")).sha256
    assert load_rig(str(tmp_path / "r")).sha256 == first
    with open(tmp_path / "r" / "jawOpen.obj", "ab") as f:
        f.write(b"# touched\n")
    assert load_rig(str(tmp_path / "r")).sha256 != first


def test_folder_target_of_another_vertex_count_is_one_line(tmp_path):
    folder = str(tmp_path / "r")
    neutral, deltas, faces = write_ict(folder)
    with open(os.path.join(folder, "mouthSmile_L.obj"), "wb") as f:
        f.write(obj_bytes(neutral[:29], faces[:27]))
    with pytest.raises(InputError) as e:
        load_rig(folder)
    assert str(e.value) == f"{folder}/mouthSmile_L.obj: 29 vertices, the neutral generic_neutral_mesh.obj has 30"


def test_folder_duplicate_names(tmp_path):
    folder = str(tmp_path / "r")
    write_ict(folder)
    with open(os.path.join(folder, "vertex_indices.json"), "w") as f:
        json.dump({"expressions": ["jawOpen", "JawOpen"]}, f)
    with pytest.raises(InputError) as e:
        load_rig(folder)
    # JawOpen.obj does not exist: named first; with both files, the duplicate is named
    assert str(e.value) == f"{folder}/vertex_indices.json: expression 'JawOpen' has no file JawOpen.obj beside it"
    with open(os.path.join(folder, "vertex_indices.json"), "w") as f:
        json.dump({"expressions": ["jawOpen", "jawOpen"]}, f)
    with pytest.raises(InputError) as e:
        load_rig(folder)
    assert str(e.value) == f"{folder}/vertex_indices.json: channel 'jawOpen' is given twice (as 'jawOpen')"


def test_folder_hostile_names_and_files(tmp_path):
    folder = str(tmp_path / "r")
    write_ict(folder)
    with open(os.path.join(folder, "vertex_indices.json"), "w") as f:
        json.dump({"expressions": ["../r/jawOpen"]}, f)
    with pytest.raises(InputError) as e:
        load_rig(folder)
    assert str(e.value) == (f"{folder}/vertex_indices.json: expression '../r/jawOpen' has no file ../r/jawOpen.obj "
                            "beside it")
    with open(os.path.join(folder, "vertex_indices.json"), "w") as f:
        f.write("[1, 2]")
    with pytest.raises(InputError) as e:
        load_rig(folder)
    assert str(e.value) == f"{folder}/vertex_indices.json: not a JSON object"
    os.remove(os.path.join(folder, "vertex_indices.json"))
    os.remove(os.path.join(folder, "jawOpen.obj"))
    os.mkfifo(os.path.join(folder, "jawOpen.obj"))  # never opened for reading
    with pytest.raises(InputError) as e:
        load_rig(folder)
    assert str(e.value) == f"{folder}/jawOpen.obj: fifo, not read"


def test_folder_needs_exactly_one_neutral(tmp_path):
    folder = str(tmp_path / "r")
    write_ict(folder)
    os.rename(os.path.join(folder, "generic_neutral_mesh.obj"), os.path.join(folder, "base.obj"))
    with pytest.raises(InputError) as e:
        load_rig(folder)
    assert str(e.value) == (f"{folder}: a rig folder holds one neutral, generic_neutral_mesh.obj or neutral.obj; "
                            "it has neither")


@pytest.mark.parametrize("glb", [True, False])
def test_gltf_reads_as_written(tmp_path, glb):
    neutral, deltas, faces = synthetic_rig()
    path = str(tmp_path / ("rig.glb" if glb else "rig.gltf"))
    doc = gltf_document(neutral, deltas, faces, NAMES, glb=glb)
    doc.save(path)
    rig = load_rig(path)
    assert rig.names == NAMES
    np.testing.assert_array_equal(rig.neutral, neutral)
    np.testing.assert_array_equal(rig.deltas, deltas)
    np.testing.assert_array_equal(rig.faces, faces)


def test_gltf_external_buffer_beside_it_only(tmp_path):
    neutral, deltas, faces = synthetic_rig()
    doc = gltf_document(neutral, deltas, faces, NAMES, glb=False)
    doc.buffers[0].uri = "rig.bin"
    raw = __import__("base64").b64decode(gltf_document(neutral, deltas, faces, NAMES, glb=False)
                                         .buffers[0].uri.partition(",")[2])
    (tmp_path / "rig.bin").write_bytes(raw)
    doc.save(str(tmp_path / "rig.gltf"))
    rig = load_rig(str(tmp_path / "rig.gltf"))
    np.testing.assert_array_equal(rig.deltas, deltas)
    doc.buffers[0].uri = "../etc/rig.bin"
    doc.save(str(tmp_path / "evil.gltf"))
    with pytest.raises(InputError) as e:
        load_rig(str(tmp_path / "evil.gltf"))
    assert str(e.value) == (f"{tmp_path}/evil.gltf: buffer 0's uri '../etc/rig.bin' is not a file beside the glTF: "
                            "not read")


def _gltf_json(tmp_path, mutate):
    neutral, deltas, faces = synthetic_rig()
    doc = json.loads(gltf_document(neutral, deltas, faces, NAMES, glb=False).to_json())
    mutate(doc)
    path = str(tmp_path / "rig.gltf")
    with open(path, "w") as f:
        json.dump(doc, f)
    with pytest.raises(InputError) as e:
        load_rig(path)
    return str(e.value).removeprefix(f"{path}: ")


def test_gltf_hostile(tmp_path):
    def no_names(d):
        del d["meshes"][0]["extras"]
    assert _gltf_json(tmp_path, no_names) == "mesh 0 has 5 morph targets but no extras.targetNames naming them"

    def fewer(d):
        d["meshes"][0]["extras"]["targetNames"] = list(NAMES[:3])
    assert _gltf_json(tmp_path, fewer) == "mesh 0 has 5 morph targets but extras.targetNames names 3"

    def twice(d):
        d["meshes"][0]["extras"]["targetNames"] = list(NAMES[:4]) + ["JAWOPEN"]
    assert _gltf_json(tmp_path, twice) == "channel 'JAWOPEN' is given twice (as 'jawOpen')"

    def past_end(d):
        d["accessors"][3]["count"] = 10 ** 12  # a count the buffer does not hold: never allocated
    assert _gltf_json(tmp_path, past_end) == ("accessor 3: 1000000000000 elements of 12 bytes run past the "
                                              "360 bytes of bufferView 3")

    def short_target(d):
        d["accessors"][3]["count"] = 29
    assert _gltf_json(tmp_path, short_target) == "morph target 'mouthSmile_L' has 29 positions, its primitive 30"

    def bad_index(d):
        d["meshes"][0]["primitives"][0]["targets"][0]["POSITION"] = 99
    assert _gltf_json(tmp_path, bad_index) == "accessors 99 does not exist"

    def view_past_buffer(d):
        d["bufferViews"][3]["byteLength"] = 10 ** 9
    assert _gltf_json(tmp_path, view_past_buffer) == ("bufferView 3 (bytes 1056 to 1000001056) runs past the 2496 "
                                                      "bytes of buffer 0")

    def stride_in_bool(d):
        d["bufferViews"][3]["byteStride"] = True
    assert _gltf_json(tmp_path, stride_in_bool) == "accessor 3: bufferView 3's offsets are no byte counts"

    def two_meshes(d):
        d["meshes"].append(d["meshes"][0])
    assert _gltf_json(tmp_path, two_meshes) == "2 meshes have morph targets; a rig is the one mesh that has them"


def test_glb_hostile(tmp_path):
    path = tmp_path / "rig.glb"
    path.write_bytes(b"glTF" + (2).to_bytes(4, "little") + (40).to_bytes(4, "little")
                     + (10 ** 9).to_bytes(4, "little") + b"JSON")
    with pytest.raises(InputError) as e:
        load_rig(str(path))
    assert str(e.value) == f"{path}: a chunk of 1000000000 bytes at byte 12 runs past the file's end"
    path.write_bytes(b"not a glb at all")
    with pytest.raises(InputError) as e:
        load_rig(str(path))
    assert str(e.value) == f"{path}: not a binary glTF (no 'glTF' header)"


@pytest.mark.parametrize("with_neutral_name", [True, False])
def test_a2f_npz_reads_as_written(tmp_path, with_neutral_name):
    path = str(tmp_path / "bs_skin.npz")
    neutral, deltas = write_a2f(path, with_neutral_name=with_neutral_name)
    rig = load_rig(path)
    assert rig.names == NAMES and rig.faces is None
    np.testing.assert_array_equal(rig.neutral, neutral)
    np.testing.assert_array_equal(rig.deltas, deltas)
    import hashlib
    assert rig.sha256 == hashlib.sha256(open(path, "rb").read()).hexdigest()


def test_a2f_npz_hostile(tmp_path):
    path = str(tmp_path / "bs_skin.npz")
    neutral, deltas, _ = synthetic_rig()
    np.savez(path, poseNames=np.array(["neutral", *NAMES], dtype=object), neutral=neutral,
             **dict(zip(NAMES, deltas, strict=True)))
    with pytest.raises(InputError) as e:
        load_rig(path)
    assert str(e.value) == f"{path}: array 'poseNames': its array is not a readable .npy (an array of Python objects)"
    write_a2f(path, names=(*NAMES[:4], "JawOpen"), neutral=neutral, deltas=deltas)
    with pytest.raises(InputError) as e:
        load_rig(path)
    assert str(e.value) == f"{path}: channel 'JawOpen' is given twice (as 'jawOpen')"
    write_a2f(path, neutral=neutral, deltas=deltas, mouthSmile_R=deltas[2][:29])
    with pytest.raises(InputError) as e:
        load_rig(path)
    assert str(e.value) == f"{path}: pose 'mouthSmile_R' is float32 of shape (29, 3), the neutral's is (30, 3)"
    np.savez(path, poseNames=np.array(["neutral", "jawOpen"]), neutral=neutral)
    with pytest.raises(InputError) as e:
        load_rig(path)
    assert str(e.value) == f"{path}: pose 'jawOpen' of 'poseNames' has no array"


def test_decode_is_neutral_plus_weighted_deltas(tmp_path):
    path = str(tmp_path / "bs_skin.npz")
    neutral, deltas = write_a2f(path)
    rig = load_rig(path)
    w = np.random.default_rng(5).uniform(0, 1, (7, len(NAMES))).astype(np.float32)
    expected = neutral.astype(np.float64) + np.einsum("tc,cvk->tvk", w.astype(np.float64), deltas.astype(np.float64))
    np.testing.assert_allclose(rig.decode(w), expected, rtol=0, atol=1e-4)  # float32 arithmetic of mm-sized values
    assert rig.decode(w).shape == (7, 30, 3) and rig.decode(w).dtype == np.float32


def test_ordered_by_name(tmp_path):
    path = str(tmp_path / "bs_skin.npz")
    _, deltas = write_a2f(path)
    rig = load_rig(path)
    sub = rig.ordered(["EYEBLINK_L", "jawOpen"])
    assert sub.names == ("eyeBlink_L", "jawOpen")
    np.testing.assert_array_equal(sub.deltas, deltas[[3, 0]])
    with pytest.raises(InputError) as e:
        rig.ordered(["jawOpen", "tongueOut"])
    assert str(e.value) == (f"{path}: the rig has no channel 'tongueOut' (5 channels: jawOpen, mouthSmile_L, "
                            "mouthSmile_R, eyeBlink_L, …)")


def test_not_a_rig(tmp_path):
    path = tmp_path / "rig.fbx"
    path.write_bytes(b"x")
    with pytest.raises(InputError) as e:
        load_rig(str(path))
    assert str(e.value) == f"{path}: not a rig: expected a folder of OBJs or a .gltf, .glb, .npz file"


def _sparse_target(doc, neutral, deltas, target=1, moved=(2, 7, 11)):
    """Make morph target ``target`` a sparse accessor without a bufferView (zeros but for ``moved``),
    as exporters write targets that move few vertices; its data appended to buffer 0."""
    blob = doc.binary_blob()
    index = np.array(moved, np.uint32).tobytes()
    values = deltas[target][list(moved)].astype(np.float32).tobytes()
    doc.bufferViews += [pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(index)),
                        pygltflib.BufferView(buffer=0, byteOffset=len(blob) + len(index), byteLength=len(values))]
    doc.set_binary_blob(blob + index + values)
    doc.buffers[0].byteLength = len(blob) + len(index) + len(values)
    doc.accessors[target + 2] = pygltflib.Accessor(
        componentType=pygltflib.FLOAT, count=len(neutral), type=pygltflib.VEC3,
        sparse=pygltflib.Sparse(count=len(moved),
                                indices=pygltflib.AccessorSparseIndices(bufferView=len(doc.bufferViews) - 2,
                                                                        componentType=pygltflib.UNSIGNED_INT),
                                values=pygltflib.AccessorSparseValues(bufferView=len(doc.bufferViews) - 1)))


def test_gltf_sparse_target(tmp_path):
    neutral, deltas, faces = synthetic_rig()
    doc = gltf_document(neutral, deltas, faces, NAMES)
    _sparse_target(doc, neutral, deltas)
    doc.save(str(tmp_path / "rig.glb"))
    rig = load_rig(str(tmp_path / "rig.glb"))
    expected = deltas.copy()
    expected[1] = 0
    expected[1][[2, 7, 11]] = deltas[1][[2, 7, 11]]
    np.testing.assert_array_equal(rig.deltas, expected)
    doc.accessors[3].count = 10 ** 12  # zeros of a claimed count would be allocated: refused
    doc.save(str(tmp_path / "rig.glb"))
    with pytest.raises(InputError) as e:
        load_rig(str(tmp_path / "rig.glb"))
    assert str(e.value) == (f"{tmp_path}/rig.glb: accessor 3: 1000000000000 elements without a bufferView, its "
                            "primitive has 30")


def test_not_finite_and_nested(tmp_path):
    path = str(tmp_path / "bs_skin.npz")
    neutral, deltas, _ = synthetic_rig()
    deltas[2, 5, 1] = np.nan
    write_a2f(path, neutral=neutral, deltas=deltas)
    with pytest.raises(InputError) as e:
        load_rig(path)
    assert str(e.value) == f"{path}: the rig holds numbers that are not finite (NaN or infinity)"
    folder = str(tmp_path / "r")
    write_ict(folder)
    with open(os.path.join(folder, "vertex_indices.json"), "w") as f:
        f.write("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError) as e:
        load_rig(folder)
    assert str(e.value) == f"{folder}/vertex_indices.json: not a JSON object"
