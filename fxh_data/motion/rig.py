"""Blendshape rigs: a neutral mesh and one vertex delta per named channel, ``Rig``, read by ``load_rig``.

A rig turns weights (T, C) into vertices (T, V, 3): ``neutral + Σ_c w_c · delta_c`` (``Rig.decode``),
and back (``fxh_data.motion.fit``). Three forms are read, each under fxh's input rules (every
file opened is a regular file, read whole within the bound of a file read whole, arrays made from
the bytes read, never from a size a header claims, no pickle):

- a folder of OBJs, as ICT-FaceKit ships its model (github:ICT-VGL/ICT-FaceKit, ``FaceXModel/``,
  read by ``Scripts/face_model_io.py``): the neutral is ``generic_neutral_mesh.obj`` (or
  ``neutral.obj``), each channel ``<name>.obj`` of the same vertices, the delta being the target
  less the neutral. Where ``vertex_indices.json`` (ICT's model config) lists ``expressions``, those
  are the channels, in its order (its ``identity000.obj``… beside them are identity shapes, not
  channels); otherwise every other ``.obj`` of the folder is one, in sorted order. Read with fxh's
  own OBJ reader (``fxh_data.io.mesh.read_obj``: every vertex in file order).
- a ``.gltf`` / ``.glb`` with morph targets: the one mesh that has them; its primitives' POSITIONs
  (concatenated, primitive by primitive) are the neutral, each morph target's POSITION the delta
  (glTF 2.0 stores targets as displacements), the names the mesh's ``extras.targetNames`` (the
  convention Blender's exporter and three.js's loader use). The container and accessors are read
  here with ``json`` and ``struct``: trimesh (5.2) drops morph targets, and pygltflib trusts its input
  (a chunk before the JSON fails with an AttributeError, a buffer's uri is opened wherever it
  points, a fifo included); checking every offset against the bytes read is the part that matters,
  and it is the same code with either. External buffers must lie in the glTF's own folder.
- NVIDIA Audio2Face-3D's blendshape ``.npz`` (github:NVIDIA/Audio2Face-3D-Training-Framework,
  ``docs/preparing_animation_data.md``, "Skin Blend Shapes"): ``poseNames`` (the neutral then the
  shapes; a list without a ``neutral`` entry, as that page's own export script writes, is read as
  the shapes alone), ``neutral`` (V, 3), one (V, 3) delta per pose name, ``frontalMask``,
  ``rig_version`` (both kept out of the rig: they steer NVIDIA's solver, not the shapes).

``sha256`` identifies the rig's bytes: the file's own digest, or for a folder (and a ``.gltf`` with
external buffers) the digest of a ``sha256sum``-style listing of every file read.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import os
import struct
from dataclasses import dataclass

import numpy as np

from fxh_data.dataset.shards import read_npy_header
from fxh_data.errors import InputError
from fxh_data.io.archive import read_file_hashed
from fxh_data.io.mesh import read_obj
from fxh_data.io.names import safe_text
from fxh_data.io.npz import npz_arrays
from fxh_data.motion.channels import _key as channel_key

ICT_NEUTRALS = ("generic_neutral_mesh.obj", "neutral.obj")  # a rig folder's neutral: ICT-FaceKit's name, the plain one
ICT_CONFIG = "vertex_indices.json"  # ICT-FaceKit's model config; its "expressions" are the channels
A2F_NEUTRAL, A2F_NAMES = "neutral", "poseNames"  # Audio2Face-3D's .npz fields
GLB_MAGIC, GLB_JSON, GLB_BIN = b"glTF", 0x4E4F534A, 0x004E4942
GLTF_FLOAT = 5126  # componentType of a float32 accessor
GLTF_INDEX_TYPES = {5121: "<u1", 5123: "<u2", 5125: "<u4"}  # unsigned byte, short, int
GLTF_TRIANGLES = 4  # a primitive's mode: triangle list (the default)
DATA_URI = "data:"
RIG_SUFFIXES = (".gltf", ".glb", ".npz")
NPY_HEADER_BYTES = 1 << 20  # more than any .npy header numpy writes (fxh_data.io.npz reads it from as many)


@dataclass(frozen=True, eq=False)
class Rig:
    """A blendshape rig: ``names`` (C channel names, in the rig's order), ``neutral`` (V, 3) float32
    and ``deltas`` (C, V, 3) float32 in the rig's units (metres for fxh's data), ``faces`` (F, 3)
    int64 triangles or None, ``source`` (what was read, for messages) and ``sha256`` (its bytes)."""

    names: tuple[str, ...]
    neutral: np.ndarray
    deltas: np.ndarray
    faces: np.ndarray | None
    source: str
    sha256: str

    @property
    def vertices(self) -> int:
        return len(self.neutral)

    def decode(self, weights: np.ndarray) -> np.ndarray:
        """(T, V, 3) float32 vertices of (T, C) weights in the rig's channel order."""
        weights = np.asarray(weights, np.float32)
        if weights.ndim != 2 or weights.shape[1] != len(self.names):
            raise InputError(self.source, f"weights of shape {weights.shape}, expected (T, {len(self.names)}) for "
                             f"the rig's {len(self.names)} channels", "unreadable")
        flat = weights @ self.deltas.reshape(len(self.names), -1)
        return (flat.reshape(len(weights), -1, 3) + self.neutral).astype(np.float32, copy=False)

    def ordered(self, names: tuple[str, ...] | list[str]) -> Rig:
        """The rig of just these channels, in this order (matched by name, case aside, as
        ``channels.order_into`` matches): InputError naming the rig and the channel for one it
        lacks or one asked twice."""
        index = {channel_key(n): i for i, n in enumerate(self.names)}
        picked: list[int] = []
        for name in names:
            at = index.get(channel_key(name))
            if at is None:
                raise InputError(self.source, f"the rig has no channel {name!r} ({len(self.names)} channels: "
                                 f"{', '.join(self.names[:4])}{', …' if len(self.names) > 4 else ''})", "unreadable")
            if at in picked:
                raise InputError(self.source, f"channel {name!r} is asked for twice", "unreadable")
            picked.append(at)
        return Rig(names=tuple(self.names[i] for i in picked), neutral=self.neutral, deltas=self.deltas[picked],
                   faces=self.faces, source=self.source, sha256=self.sha256)


def load_rig(path: str) -> Rig:
    """The rig at ``path`` (a folder of OBJs, a ``.gltf``/``.glb``, an Audio2Face-3D ``.npz``: the
    module docstring); InputError, one line naming the file at fault, for anything else."""
    label = safe_text(path)
    if os.path.isdir(path):
        return _folder_rig(path, label)
    name = path.lower()
    if name.endswith(".npz"):
        data, digest = read_file_hashed(path, label)
        return _npz_rig(data, label, digest)
    if name.endswith((".gltf", ".glb")):
        return _gltf_rig(path, label)
    raise InputError(label, f"not a rig: expected a folder of OBJs or a {', '.join(RIG_SUFFIXES)} file", "unreadable")


def _check_names(names: list[str], label: str) -> None:
    """InputError unless the channel names are some, none empty, none given twice (case aside)."""
    if not names:
        raise InputError(label, "a rig of no channels", "unreadable")
    seen: dict[str, str] = {}
    for name in names:
        if not name.strip():
            raise InputError(label, "a channel has an empty name", "unreadable")
        if channel_key(name) in seen:
            raise InputError(label, f"channel {name!r} is given twice (as {seen[channel_key(name)]!r})", "unreadable")
        seen[channel_key(name)] = name


def _rig(names: list[str], neutral: np.ndarray, deltas: np.ndarray, faces: np.ndarray | None, label: str,
         digest: str) -> Rig:
    """The Rig, once its names are checked and its numbers known to be finite."""
    _check_names(names, label)
    neutral = np.ascontiguousarray(neutral, np.float32)
    deltas = np.ascontiguousarray(deltas, np.float32)
    if not (np.isfinite(neutral).all() and np.isfinite(deltas).all()):
        raise InputError(label, "the rig holds numbers that are not finite (NaN or infinity)", "unreadable")
    return Rig(names=tuple(names), neutral=neutral, deltas=deltas, faces=faces, source=label, sha256=digest)


def _listing_digest(digests: dict[str, str]) -> str:
    """The sha256 of a ``sha256sum``-style listing (``<sha256>  <name>``, sorted by name) of the files read."""
    listing = "".join(f"{d}  {n}\n" for n, d in sorted(digests.items()))
    return hashlib.sha256(listing.encode()).hexdigest()


# --- a folder of OBJs (ICT-FaceKit) ---------------------------------------------------------------

def _folder_rig(folder: str, label: str) -> Rig:
    try:
        files = {e.name for e in os.scandir(folder)}
    except OSError as exc:
        raise InputError(label, f"the rig folder cannot be listed ({exc.strerror})", "unreadable") from None
    neutrals = [n for n in ICT_NEUTRALS if n in files]
    if len(neutrals) != 1:
        raise InputError(label, f"a rig folder holds one neutral, {' or '.join(ICT_NEUTRALS)}; it has "
                         f"{' and '.join(neutrals) if neutrals else 'neither'}", "unreadable")
    digests: dict[str, str] = {}
    channels = _folder_channels(folder, label, files, neutrals[0], digests)
    names = list(channels)
    neutral_path = os.path.join(folder, neutrals[0])
    data, digests[neutrals[0]] = read_file_hashed(neutral_path, safe_text(neutral_path))
    neutral, faces = read_obj(data, safe_text(neutral_path))
    deltas = np.empty((len(names), len(neutral), 3), np.float32)
    for c, file in enumerate(channels.values()):
        path = os.path.join(folder, file)
        data, digests[file] = read_file_hashed(path, safe_text(path))
        target, _ = read_obj(data, safe_text(path), faces=False)
        if len(target) != len(neutral):
            raise InputError(safe_text(path), f"{len(target)} vertices, the neutral {neutrals[0]} has {len(neutral)}",
                             "unreadable")
        deltas[c] = target - neutral
    return _rig(names, neutral, deltas, faces, label, _listing_digest(digests))


def _folder_channels(folder: str, label: str, files: set[str], neutral: str,
                     digests: dict[str, str]) -> dict[str, str]:
    """The channels of a rig folder, name → its file: ICT's config's ``expressions`` where it has
    one (``<name>.obj`` each), else the stems of its other ``.obj`` files, sorted."""
    if ICT_CONFIG not in files:
        objs = sorted(n for n in files if n.lower().endswith(".obj") and n != neutral)
        if len({channel_key(n[:-4]) for n in objs}) != len(objs):
            _check_names([n[:-4] for n in objs], label)
        return {n[:-4]: n for n in objs}
    path = os.path.join(folder, ICT_CONFIG)
    data, digests[ICT_CONFIG] = read_file_hashed(path, safe_text(path))
    try:
        expressions = json.loads(data).get("expressions")
    except (ValueError, AttributeError, RecursionError):  # JSON other than an object; nested past the parser
        raise InputError(safe_text(path), "not a JSON object", "unreadable") from None
    if not isinstance(expressions, list) or not all(isinstance(e, str) for e in expressions):
        raise InputError(safe_text(path), "has no 'expressions' list of names", "unreadable")
    for name in expressions:
        if name != os.path.basename(name) or name in ("", ".", "..") or f"{name}.obj" not in files:
            raise InputError(safe_text(path), f"expression {name!r} has no file {name}.obj beside it", "unreadable")
    _check_names(expressions, safe_text(path))
    return {name: f"{name}.obj" for name in expressions}


# --- Audio2Face-3D's .npz -------------------------------------------------------------------------

def _npy_array(npy: bytearray, label: str) -> np.ndarray:
    """The array of ``.npy`` bytes whose header ``fxh_data.io.npz`` checked against their size."""
    try:
        _, dtype, shape, fortran, offset = read_npy_header(bytes(memoryview(npy)[:NPY_HEADER_BYTES]))
    except (ValueError, EOFError, SyntaxError) as exc:
        raise InputError(label, f"not a readable .npy ({exc})", "unreadable") from None
    count = int(np.prod(shape, dtype=np.int64))
    return np.frombuffer(npy, dtype, count, offset).reshape(shape, order="F" if fortran else "C")


def _npz_rig(data: bytes, label: str, digest: str) -> Rig:
    members = npz_arrays(data, label)
    for field in (A2F_NAMES, A2F_NEUTRAL):
        if field not in members:
            raise InputError(label, f"no {field!r} array: not an Audio2Face-3D blendshape .npz", "unreadable")
    names_array = _npy_array(members[A2F_NAMES], f"{label}: array {A2F_NAMES!r}")
    if names_array.ndim != 1 or names_array.dtype.kind != "U":
        raise InputError(label, f"{A2F_NAMES!r} is {names_array.dtype} of shape {names_array.shape}, expected a "
                         "list of names", "unreadable")
    names = [str(n) for n in names_array]
    if names and channel_key(names[0]) == A2F_NEUTRAL:
        names = names[1:]
    neutral = _npy_array(members[A2F_NEUTRAL], f"{label}: array {A2F_NEUTRAL!r}")
    if neutral.ndim != 2 or neutral.shape[1] != 3 or neutral.dtype.kind != "f":
        raise InputError(label, f"{A2F_NEUTRAL!r} is {neutral.dtype} of shape {neutral.shape}, expected (V, 3) "
                         "floats", "unreadable")
    _check_names(names, label)
    deltas = np.empty((len(names), len(neutral), 3), np.float32)
    for c, name in enumerate(names):
        if name not in members:
            raise InputError(label, f"pose {name!r} of {A2F_NAMES!r} has no array", "unreadable")
        delta = _npy_array(members[name], f"{label}: array {name!r}")
        if delta.shape != neutral.shape or delta.dtype.kind != "f":
            raise InputError(label, f"pose {name!r} is {delta.dtype} of shape {delta.shape}, the neutral's is "
                             f"{neutral.shape}", "unreadable")
        deltas[c] = delta
    return _rig(names, neutral, deltas, None, label, digest)


# --- glTF 2.0 morph targets -----------------------------------------------------------------------

def _gltf_rig(path: str, label: str) -> Rig:
    data, digest = read_file_hashed(path, label)
    if path.lower().endswith(".glb"):
        doc, blob = _glb(data, label)
    else:
        doc, blob = _json_object(data, label), None
    buffers, digests = _gltf_buffers(doc, blob, os.path.dirname(path), label)
    if digests:
        digests[os.path.basename(path)] = digest
        digest = _listing_digest(digests)
    index, mesh = _morph_mesh(doc, label)
    what = f"mesh {mesh['name']!r}" if isinstance(mesh.get("name"), str) else f"mesh {index}"
    extras = mesh.get("extras")
    names = extras.get("targetNames") if isinstance(extras, dict) else None
    primitives = mesh["primitives"]
    counts = {len(p.get("targets") or ()) for p in primitives}
    if len(counts) != 1:
        raise InputError(label, f"the primitives of {what} have different numbers of morph "
                         f"targets ({', '.join(map(str, sorted(counts)))})", "unreadable")
    (count,) = counts
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputError(label, f"{what} has {count} morph targets but no "
                         "extras.targetNames naming them", "unreadable")
    if len(names) != count:
        raise InputError(label, f"{what} has {count} morph targets but extras.targetNames "
                         f"names {len(names)}", "unreadable")
    _check_names(names, label)
    neutrals, deltas, faces, offset = [], [], [], 0
    for p in primitives:
        attributes = p.get("attributes")
        if not isinstance(attributes, dict) or "POSITION" not in attributes:
            raise InputError(label, "a primitive without POSITION", "unreadable")
        neutral = _accessor(doc, buffers, attributes["POSITION"], "VEC3", label)
        target_deltas = np.zeros((count, len(neutral), 3), np.float32)
        for t, target in enumerate(p["targets"]):
            if not isinstance(target, dict):
                raise InputError(label, f"morph target {t} is not an object", "unreadable")
            if "POSITION" in target:
                delta = _accessor(doc, buffers, target["POSITION"], "VEC3", label, len(neutral))
                if len(delta) != len(neutral):
                    raise InputError(label, f"morph target {names[t]!r} has {len(delta)} positions, its primitive "
                                     f"{len(neutral)}", "unreadable")
                target_deltas[t] = delta
        if p.get("mode", GLTF_TRIANGLES) == GLTF_TRIANGLES:
            if "indices" in p:
                index = _accessor(doc, buffers, p["indices"], "SCALAR", label).astype(np.int64)
            else:
                index = np.arange(len(neutral) - len(neutral) % 3, dtype=np.int64)
            if len(index) % 3 or (len(index) and index.max() >= len(neutral)):
                raise InputError(label, "a primitive's indices are no triangles of its vertices", "unreadable")
            faces.append(index.reshape(-1, 3) + offset)
        neutrals.append(neutral)
        deltas.append(target_deltas)
        offset += len(neutral)
    tris = np.concatenate(faces) if faces else None
    return _rig(names, np.concatenate(neutrals), np.concatenate(deltas, axis=1), tris, label, digest)


def _json_object(data: bytes, label: str) -> dict:
    try:
        doc = json.loads(bytes(data).removeprefix(b"\xef\xbb\xbf"))
    except (ValueError, RecursionError):  # RecursionError: JSON nested deeper than the parser goes
        raise InputError(label, "not a glTF: its JSON does not parse", "unreadable") from None
    if not isinstance(doc, dict):
        raise InputError(label, "not a glTF: its JSON is no object", "unreadable")
    return doc


def _glb(data: bytes, label: str) -> tuple[dict, bytes | None]:
    """A .glb's JSON document and its BIN chunk (None without one): the 12-byte header, then chunks
    of (length, type, bytes), each within the bytes read."""
    if len(data) < 12 or data[:4] != GLB_MAGIC:
        raise InputError(label, "not a binary glTF (no 'glTF' header)", "unreadable")
    doc, blob, at = None, None, 12
    while at + 8 <= len(data):
        length, kind = struct.unpack_from("<II", data, at)
        at += 8
        if at + length > len(data):
            raise InputError(label, f"a chunk of {length} bytes at byte {at - 8} runs past the file's end",
                             "unreadable")
        if kind == GLB_JSON and doc is None:
            doc = _json_object(data[at:at + length], label)
        elif kind == GLB_BIN and blob is None and doc is not None:
            blob = data[at:at + length]
        at += length
    if doc is None:
        raise InputError(label, "a binary glTF without its JSON chunk first", "unreadable")
    return doc, blob


def _gltf_buffers(doc: dict, blob: bytes | None, folder: str, label: str) -> tuple[list[bytes], dict[str, str]]:
    """Each buffer's bytes (the GLB's BIN chunk, a base64 data URI, or a file in the glTF's own
    folder), and the digests of the files read for them."""
    out, digests = [], {}
    entries = doc.get("buffers") or []
    if not isinstance(entries, list):
        raise InputError(label, "'buffers' is no list", "unreadable")
    for i, buf in enumerate(entries):
        uri = buf.get("uri") if isinstance(buf, dict) else None
        if uri is None:
            if blob is None or i:
                raise InputError(label, f"buffer {i} has no uri and no binary chunk holds it", "unreadable")
            out.append(blob)
        elif not isinstance(uri, str):
            raise InputError(label, f"buffer {i}'s uri is no text", "unreadable")
        elif uri.startswith(DATA_URI):
            try:
                out.append(base64.b64decode(uri.partition(",")[2], validate=True))
            except (binascii.Error, ValueError):
                raise InputError(label, f"buffer {i}'s data uri is not base64", "unreadable") from None
        else:
            name = uri.replace("%20", " ")
            if name != os.path.basename(name) or name in ("", ".", ".."):
                raise InputError(label, f"buffer {i}'s uri {safe_text(uri)!r} is not a file beside the glTF: "
                                 "not read", "unsafe_member")
            path = os.path.join(folder, name)
            data, digests[name] = read_file_hashed(path, safe_text(path))
            out.append(data)
    return out, digests


def _morph_mesh(doc: dict, label: str) -> tuple[int, dict]:
    """The one mesh with morph targets (a rig is one mesh), and its index."""
    meshes = doc.get("meshes")
    if not isinstance(meshes, list) or not meshes:
        raise InputError(label, "a glTF without meshes", "unreadable")
    morphed = []
    for index, mesh in enumerate(meshes):
        primitives = mesh.get("primitives") if isinstance(mesh, dict) else None
        if not isinstance(primitives, list) or not primitives or not all(isinstance(p, dict) for p in primitives):
            raise InputError(label, "a mesh without a list of primitives", "unreadable")
        if any(p.get("targets") for p in primitives):
            morphed.append((index, mesh))
    if len(morphed) != 1:
        raise InputError(label, f"{len(morphed)} meshes have morph targets; a rig is the one mesh that has them",
                         "unreadable")
    for p in morphed[0][1]["primitives"]:
        if not isinstance(p.get("targets", []), list):
            raise InputError(label, "a primitive's targets are no list", "unreadable")
    return morphed[0]


def _entry(doc: dict, kind: str, index, label: str) -> dict:
    entries = doc.get(kind)
    if not isinstance(index, int) or isinstance(index, bool) or not isinstance(entries, list) \
            or not 0 <= index < len(entries) or not isinstance(entries[index], dict):
        raise InputError(label, f"{kind} {index!r} does not exist", "unreadable")
    return entries[index]


def _accessor(doc: dict, buffers: list[bytes], index, shape: str, label: str, known: int | None = None) -> np.ndarray:
    """Accessor ``index``'s numbers: (N, 3) float32 for a VEC3 of floats, (N,) for a SCALAR of
    unsigned integers; a sparse accessor's substitutions applied. Every byte range is checked
    against the buffer's actual bytes; a sparse accessor without a bufferView (zeros but for its
    substitutions: a morph target's usual form) must have ``known`` elements (its primitive's
    vertex count, read from bytes), so that nothing is allocated from a count the file claims."""
    acc = _entry(doc, "accessors", index, label)
    what = f"accessor {index}"
    if acc.get("type") != shape:
        raise InputError(label, f"{what} is {acc.get('type')!r}, expected {shape}", "unreadable")
    component = acc.get("componentType")
    if shape == "VEC3":
        if component != GLTF_FLOAT or acc.get("normalized"):
            raise InputError(label, f"{what}: positions of componentType {component!r}, expected float "
                             f"({GLTF_FLOAT})", "unreadable")
        dtype, width = np.dtype("<f4"), 3
    else:
        if component not in GLTF_INDEX_TYPES:
            raise InputError(label, f"{what}: indices of componentType {component!r}", "unreadable")
        dtype, width = np.dtype(GLTF_INDEX_TYPES[component]), 1
    count = acc.get("count")
    if not isinstance(count, int) or count < 0:
        raise InputError(label, f"{what} has no count", "unreadable")
    if "bufferView" in acc:
        values = _view(doc, buffers, acc["bufferView"], acc.get("byteOffset", 0), count, dtype, width, what, label)
    elif "sparse" not in acc:
        raise InputError(label, f"{what} has neither a bufferView nor sparse values", "unreadable")
    elif known is None:
        raise InputError(label, f"{what}: {shape} values without a bufferView", "unreadable")
    elif count != known:
        raise InputError(label, f"{what}: {count} elements without a bufferView, its primitive has {known}",
                         "unreadable")
    else:
        values = np.zeros((count, width), dtype)
    sparse = acc.get("sparse")
    if sparse is not None:
        values = np.array(values)
        n = sparse.get("count") if isinstance(sparse, dict) else None
        if not isinstance(n, int) or not 0 < n <= count:
            raise InputError(label, f"{what}: sparse count {n!r} of {count}", "unreadable")
        ind, val = sparse.get("indices") or {}, sparse.get("values") or {}
        if ind.get("componentType") not in GLTF_INDEX_TYPES:
            raise InputError(label, f"{what}: sparse indices of componentType {ind.get('componentType')!r}",
                             "unreadable")
        at = _view(doc, buffers, ind.get("bufferView"), ind.get("byteOffset", 0), n,
                   np.dtype(GLTF_INDEX_TYPES[ind["componentType"]]), 1, what, label)[:, 0].astype(np.int64)
        sub = _view(doc, buffers, val.get("bufferView"), val.get("byteOffset", 0), n, dtype, width, what, label)
        if at.max() >= count:
            raise InputError(label, f"{what}: a sparse index past its {count} elements", "unreadable")
        values[at] = sub
    return values if width == 3 else values[:, 0]


def _view(doc: dict, buffers: list[bytes], view_index, offset, count: int, dtype: np.dtype, width: int, what: str,
          label: str) -> np.ndarray:
    """(count, width) elements of ``dtype`` from buffer view ``view_index`` at ``offset``, read with
    the view's stride, every byte of them within the view and the view within its buffer."""
    view = _entry(doc, "bufferViews", view_index, label)
    buffer = view.get("buffer")
    if not isinstance(buffer, int) or not 0 <= buffer < len(buffers):
        raise InputError(label, f"bufferView {view_index} refers to buffer {buffer!r}, which does not exist",
                         "unreadable")
    data = buffers[buffer]
    start, length = view.get("byteOffset", 0), view.get("byteLength")
    element = dtype.itemsize * width
    stride = view.get("byteStride") or element
    numbers = (start, length, offset, stride)
    if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in numbers) or stride < element:
        raise InputError(label, f"{what}: bufferView {view_index}'s offsets are no byte counts", "unreadable")
    span = offset + (count - 1) * stride + element if count else 0
    if start + length > len(data):
        raise InputError(label, f"bufferView {view_index} (bytes {start} to {start + length}) runs past the "
                         f"{len(data)} bytes of buffer {buffer}", "unreadable")
    if span > length:
        raise InputError(label, f"{what}: {count} elements of {element} bytes run past the {length} bytes of "
                         f"bufferView {view_index}", "unreadable")
    if not count:
        return np.zeros((0, width), dtype)
    raw = np.frombuffer(data, np.uint8, span, start + offset)
    rows = np.lib.stride_tricks.as_strided(raw, (count, element), (stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width)
