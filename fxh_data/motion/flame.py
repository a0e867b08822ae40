"""FLAME (Li et al. 2017): the user's own model file, its forward pass, and fitting its parameters
to FLAME-topology vertices.

``load_flame(path)`` reads ``generic_model.pkl`` (FLAME 2020 and earlier: chumpy arrays, a scipy
sparse ``J_regressor``) or ``flame2023.pkl`` (numpy arrays) through fxh's restricted unpickler
(fxh_data/io/safe_pickle.py: neither chumpy nor scipy is imported, nothing in the file runs) and
checks every array's shape: ``v_template`` (5023, 3), ``shapedirs`` (5023, 3, 400: 300 shape then
100 expression directions), ``posedirs`` (5023, 3, 36), ``J_regressor`` (5, 5023), ``weights``
(5023, 5), ``kintree_table`` (2, 5), ``f`` (F, 3) (docs/facts.md §10). The model is licence-gated:
fxh never ships it.

``FlameModel.decode(params, representation, shape)`` is FLAME's forward pass as the ``smplx``
package's ``FLAME`` layer computes it (smplx/lbs.py ``lbs``): shape and expression blendshapes,
the joints regressed from the shaped mesh, pose-corrective blendshapes from the 4 non-root
rotations (R − I, 36 numbers), linear blend skinning of the 5 joints (global, neck, jaw, eyes)
with Rodrigues' rotations. No translation (a parameters representation has none). Float64 inside.

``fit_flame(model, vertices, representation)`` recovers a parameters representation's ``exp`` and
kept pose joints from (T, 5023, 3) vertices: Levenberg–Marquardt on the exact Jacobian (the
expression enters linearly for a fixed pose; the rotations through the kinematic chain), all
frames of a chunk at once, a bounded number of iterations, then a second start from the previous
frame's solution for any frame the first left above the best fit.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from fxh_data.errors import InputError, UsageError
from fxh_data.io.archive import read_file_hashed
from fxh_data.io.names import safe_text
from fxh_data.io.safe_pickle import ChumpyArray, SparseMatrix, load_model_pickle
from fxh_data.motion.representation import (
    FLAME,
    FLAME_JOINTS,
    FLAME_MAX_EXP,
    FLAME_MAX_SHAPE,
    PARAMETERS,
    Representation,
)

FLAME_VERTICES = 5023  # the FLAME topology's vertex count
POSE_FEATURES = 9 * (len(FLAME_JOINTS) - 1)  # the pose-corrective basis: (R − I) of each non-root joint
CHUNK_FRAMES = 16  # frames decoded or fitted at once: bounds the (frames, 5023, 3, parameters) Jacobian
MAX_ITERATIONS = 30  # Levenberg–Marquardt iterations per start
STEP_TOLERANCE = 1e-10  # a frame has converged when its step is smaller (radians / expression units)
_SMALL_ANGLE = 1e-6  # below it (radians) Rodrigues' series replaces its closed form


@dataclass(frozen=True)
class FlameFit:
    """``params``: (T, C) float32 in the representation's channel order; ``residual``: (T,)
    float64 metres RMS over the vertices of the decoded ``params`` against the given vertices."""

    params: np.ndarray
    residual: np.ndarray


@dataclass(frozen=True, eq=False)
class FlameModel:
    """A FLAME model file's arrays, float64 (module docstring). ``parents``: each joint's parent
    (the root's -1); ``faces`` (F, 3) int64; ``source``: the file; ``sha256``: its bytes';
    ``chumpy``: whether it held chumpy arrays (the 2020-and-earlier pickles)."""

    v_template: np.ndarray  # (5023, 3)
    shapedirs: np.ndarray  # (5023, 3, 400): 300 shape, then 100 expression directions
    posedirs: np.ndarray  # (5023, 3, 36)
    j_regressor: np.ndarray  # (5, 5023)
    weights: np.ndarray  # (5023, 5)
    parents: tuple[int, ...]
    faces: np.ndarray
    source: str
    sha256: str
    chumpy: bool

    def decode(self, params: np.ndarray, representation: Representation,
               shape: np.ndarray | None = None) -> np.ndarray:
        """(T, 5023, 3) float64 vertices of (T, C) ``params`` of a FLAME parameters
        ``representation`` (its ``exp`` coefficients, then each kept joint's axis-angle in
        radians; joints not kept are at rest). ``shape``: the subject's (representation.shape,)
        coefficients (templates.npz), None for the mean head."""
        exp, pose = _split(params, representation)
        base = self._shaped(shape, representation)
        out = np.empty((len(exp), FLAME_VERTICES, 3))
        for start in range(0, len(exp), CHUNK_FRAMES):
            part = slice(start, start + CHUNK_FRAMES)
            out[part] = self._forward(base, exp[part], pose[part])[0]
        return out

    # --- the forward pass ---------------------------------------------------------------------
    def _shaped(self, shape: np.ndarray | None, representation: Representation) -> np.ndarray:
        """The template plus the shape blendshapes: (5023, 3)."""
        if shape is None:
            return self.v_template
        shape = np.asarray(shape, dtype=np.float64)
        if shape.shape != (representation.shape,) or not np.isfinite(shape).all():
            raise UsageError(f"FLAME shape coefficients of shape {list(shape.shape)}: the representation "
                             f"declares {representation.shape}, finite")
        return self.v_template + self.shapedirs[:, :, :len(shape)] @ shape

    def _forward(self, base: np.ndarray, exp: np.ndarray, pose: np.ndarray):
        """Vertices (T, V, 3) of ``exp`` (T, E) and ``pose`` (T, 5, 3), and what the Jacobian
        needs: the posed-but-unskinned mesh, the rotations, the joints, the world rotations and
        translations, the blended per-vertex rotations."""
        e = exp.shape[1]
        v_shaped = base + np.einsum("vdk,tk->tvd", self.shapedirs[:, :, FLAME_MAX_SHAPE:FLAME_MAX_SHAPE + e], exp)
        joints = np.einsum("jv,tvd->tjd", self.j_regressor, v_shaped)
        rot = rodrigues(pose)  # (T, 5, 3, 3)
        feature = (rot[:, 1:] - np.eye(3)).reshape(len(exp), POSE_FEATURES)
        v_posed = v_shaped + (feature @ self._posedirs_rows).reshape(v_shaped.shape)
        world, trans = self._chain(rot, joints)
        offset = trans - np.einsum("tjab,tjb->tja", world, joints)  # each joint's skinning translation
        blended = np.einsum("vj,tjab->tvab", self.weights, world)
        verts = np.einsum("tvab,tvb->tva", blended, v_posed) + np.einsum("vj,tja->tva", self.weights, offset)
        return verts, v_posed, rot, joints, world, trans, blended

    def _chain(self, rot: np.ndarray, joints: np.ndarray):
        """World rotations (T, J, 3, 3) and joint positions (T, J, 3) down the kinematic tree."""
        world, trans = np.empty_like(rot), np.empty_like(joints)
        world[:, 0], trans[:, 0] = rot[:, 0], joints[:, 0]
        for j in range(1, len(self.parents)):
            p = self.parents[j]
            world[:, j] = world[:, p] @ rot[:, j]
            trans[:, j] = np.einsum("tab,tb->ta", world[:, p], joints[:, j] - joints[:, p]) + trans[:, p]
        return world, trans

    @property
    def _posedirs_rows(self) -> np.ndarray:
        """(36, 3V): smplx's layout (``posedirs.reshape(-1, 36).T``)."""
        return self.posedirs.reshape(-1, POSE_FEATURES).T


def rodrigues(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3), radians."""
    theta2 = np.sum(axis_angle * axis_angle, axis=-1)[..., None, None]
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)  # sin θ / θ
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))  # (1 − cos θ) / θ²
    k = _skew(axis_angle)
    return np.eye(3) + a * k + b * (k @ k)


def _rodrigues_derivative(axis_angle: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """∂R/∂v_c (..., 3 (c), 3, 3) of R = rodrigues(v) (Gallego & Yezzi 2015, eq. 9:
    (v_c [v]× + [v × (I − R) e_c]×) R / |v|²; [e_c]× at the origin)."""
    theta2 = np.sum(axis_angle * axis_angle, axis=-1)
    small = theta2 < _SMALL_ANGLE ** 2
    eye = np.eye(3)
    k = _skew(axis_angle)
    cols = np.swapaxes(eye - rot, -1, -2)  # row c: (I − R) e_c
    cross = np.cross(axis_angle[..., None, :], cols)  # (..., 3 (c), 3)
    general = (axis_angle[..., :, None, None] * k[..., None, :, :] + _skew(cross)) @ rot[..., None, :, :]
    general = general / np.where(small, 1.0, theta2)[..., None, None, None]
    at_origin = np.broadcast_to(_skew(eye), general.shape)
    return np.where(small[..., None, None, None], at_origin, general)


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]× (..., 3, 3) of vectors (..., 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _kept(representation: Representation) -> list[int]:
    """The FLAME joint index of each kept pose joint, in the representation's order."""
    if representation.kind != PARAMETERS or representation.model != FLAME:
        raise UsageError(f"FLAME decodes FLAME parameters, not {representation.describe()}")
    return [FLAME_JOINTS.index(j) for j in representation.pose_joints]


def _split(params: np.ndarray, representation: Representation) -> tuple[np.ndarray, np.ndarray]:
    """(T, E) expression and (T, 5, 3) pose (joints not kept at zero) of (T, C) ``params``."""
    kept = _kept(representation)
    params = np.asarray(params)
    if params.ndim != 2 or params.shape[1] != representation.width:
        raise UsageError(f"FLAME parameters of shape {list(params.shape)}: expected (frames, "
                         f"{representation.width}) for {representation.describe()}")
    params = params.astype(np.float64)
    exp = params[:, :representation.exp]
    pose = np.zeros((len(params), len(FLAME_JOINTS), 3))
    pose[:, kept] = params[:, representation.exp:].reshape(len(params), len(kept), 3)
    return exp, pose


# --- loading ------------------------------------------------------------------------------------
_SHAPES = {  # the arrays decode uses and their shapes: V vertices, J joints
    "v_template": (FLAME_VERTICES, 3),
    "shapedirs": (FLAME_VERTICES, 3, FLAME_MAX_SHAPE + FLAME_MAX_EXP),
    "posedirs": (FLAME_VERTICES, 3, POSE_FEATURES),
    "J_regressor": (len(FLAME_JOINTS), FLAME_VERTICES),
    "weights": (FLAME_VERTICES, len(FLAME_JOINTS)),
    "kintree_table": (2, len(FLAME_JOINTS)),
}


def load_flame(path: str) -> FlameModel:
    """The FLAME model in ``path`` (``generic_model.pkl``, ``flame2023.pkl``); InputError naming
    the file and the array for anything that is not a FLAME model's (module docstring)."""
    label = safe_text(os.path.basename(path))
    data, sha256 = read_file_hashed(path, label)
    content = load_model_pickle(data, label)
    if not isinstance(content, dict):
        raise InputError(label, f"a pickle of {type(content).__name__}, not a FLAME model's dict of arrays")
    chumpy = any(isinstance(v, ChumpyArray) for v in content.values())
    arrays = {name: _array(content, name, shape, label) for name, shape in _SHAPES.items()}
    faces = _array(content, "f", None, label)
    if (faces.ndim != 2 or faces.shape[1] != 3 or not len(faces) or faces.dtype.kind not in "iu"
            or int(faces.min()) < 0 or int(faces.max()) >= FLAME_VERTICES):
        raise InputError(label, f"array 'f' of shape {list(faces.shape)} ({faces.dtype}): expected (faces, 3) "
                         f"vertex indices below {FLAME_VERTICES}")
    table = arrays.pop("kintree_table")
    parents = (-1,) + tuple(int(p) for p in table[0, 1:])
    if any(not 0 <= p < j for j, p in enumerate(parents) if j):
        raise InputError(label, f"array 'kintree_table': parents {list(parents[1:])} of joints 1… are no "
                         "kinematic tree (each joint's parent comes before it)")
    for name, a in arrays.items():
        if a.dtype.kind not in "fiu" or not np.isfinite(a).all():
            raise InputError(label, f"array {name!r}: not all finite numbers")
    return FlameModel(v_template=arrays["v_template"].astype(np.float64),
                      shapedirs=arrays["shapedirs"].astype(np.float64),
                      posedirs=arrays["posedirs"].astype(np.float64),
                      j_regressor=arrays["J_regressor"].astype(np.float64),
                      weights=arrays["weights"].astype(np.float64), parents=parents,
                      faces=faces.astype(np.int64), source=label, sha256=sha256, chumpy=chumpy)


def _array(content: dict, name: str, shape: tuple[int, ...] | None, label: str) -> np.ndarray:
    """``content[name]`` as an ndarray of ``shape`` (any, for None): a chumpy array's own, a sparse
    matrix made dense once its shape is checked."""
    if name not in content:
        raise InputError(label, f"no array {name!r}: not a FLAME model")
    value = content[name]
    if isinstance(value, ChumpyArray):
        value = value.x
    if isinstance(value, SparseMatrix):
        if shape is not None and value.shape != shape:
            raise InputError(label, f"array {name!r} of shape {list(value.shape)}: expected {list(shape)}")
        return value.dense(label, f"array {name!r}")
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
        raise InputError(label, f"{name!r} is {type(value).__name__}, not an array of numbers")
    if shape is not None and value.shape != shape:
        raise InputError(label, f"array {name!r} of shape {list(value.shape)}: expected {list(shape)}")
    return value


# --- fitting ------------------------------------------------------------------------------------
def fit_flame(model: FlameModel, vertices: np.ndarray, representation: Representation,
              shape: np.ndarray | None = None) -> FlameFit:
    """The ``representation``'s parameters (its ``exp`` and kept pose joints; the others stay at
    rest) that best reproduce ``vertices`` (T, 5023, 3), metres, in least squares over all vertex
    coordinates; ``shape``: the subject's coefficients (as for ``decode``), None for the mean head.
    Module docstring for the method."""
    kept = _kept(representation)
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 3 or vertices.shape[1:] != (FLAME_VERTICES, 3) or not np.isfinite(vertices).all():
        raise UsageError(f"FLAME fits (frames, {FLAME_VERTICES}, 3) finite vertices, not {list(vertices.shape)}")
    base = model._shaped(shape, representation)
    width, frames = representation.width, len(vertices)
    params = np.zeros((frames, width))
    cost = np.full(frames, np.inf)
    for start in range(0, frames, CHUNK_FRAMES):
        part = slice(start, start + CHUNK_FRAMES)
        params[part], cost[part] = _solve(model, base, vertices[part], np.zeros((len(vertices[part]), width)),
                                          representation.exp, kept)
    # second start, from the previous frame's solution, for frames the first left above the best fit
    floor = max(float(np.min(cost)) if frames else 0.0, 0.0)
    retry = np.flatnonzero(cost[1:] > 4.0 * floor + 1e-18) + 1
    for start in range(0, len(retry), CHUNK_FRAMES):
        idx = retry[start:start + CHUNK_FRAMES]
        again, again_cost = _solve(model, base, vertices[idx], params[idx - 1], representation.exp, kept)
        better = again_cost < cost[idx]
        params[idx[better]], cost[idx[better]] = again[better], again_cost[better]
    out = params.astype(np.float32)
    exp, pose = _split(out, representation)
    residual = np.empty(frames)
    for start in range(0, frames, CHUNK_FRAMES):
        part = slice(start, start + CHUNK_FRAMES)
        got = model._forward(base, exp[part], pose[part])[0]
        residual[part] = np.sqrt(np.mean(np.sum((got - vertices[part]) ** 2, axis=-1), axis=-1))
    return FlameFit(params=out, residual=residual)


def _solve(model: FlameModel, base: np.ndarray, target: np.ndarray, start: np.ndarray, e: int,
           kept: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg–Marquardt from ``start`` (T, C) for the frames ``target`` (T, V, 3) at once:
    (params (T, C), cost (T,): the sum of squared vertex errors)."""
    x = start.copy()
    frames, width = x.shape
    damping = np.full(frames, 1e-3)
    active = np.ones(frames, dtype=bool)
    residual, jac = _linearise(model, base, target, x, e, kept)
    cost = np.einsum("tn,tn->t", residual, residual)
    for _ in range(MAX_ITERATIONS):
        if not active.any():
            break
        a = np.flatnonzero(active)
        h = np.swapaxes(jac[a], 1, 2) @ jac[a]
        g = np.einsum("tnp,tn->tp", jac[a], residual[a])
        scale = np.diagonal(h, axis1=1, axis2=2) + 1e-12 * np.trace(h, axis1=1, axis2=2)[:, None] / width
        step = -np.linalg.solve(h + damping[a, None, None] * (scale[:, :, None] * np.eye(width)), g[..., None])[..., 0]
        trial = x[a] + step
        new_residual, new_jac = _linearise(model, base, target[a], trial, e, kept)
        new_cost = np.einsum("tn,tn->t", new_residual, new_residual)
        better = new_cost <= cost[a]
        took = a[better]
        x[took], residual[took], jac[took], cost[took] = trial[better], new_residual[better], new_jac[better], \
            new_cost[better]
        damping[took] = np.maximum(damping[took] / 3.0, 1e-9)
        damping[a[~better]] *= 4.0
        small = np.max(np.abs(step), axis=1) < STEP_TOLERANCE
        active[a[small | (damping[a] > 1e12)]] = False
    return x, cost


def _linearise(model: FlameModel, base: np.ndarray, target: np.ndarray, x: np.ndarray, e: int,
               kept: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The residual (T, 3V) of parameters ``x`` (T, C) against ``target`` and its exact Jacobian
    (T, 3V, C): the expression columns through the blendshapes and the joints they move, the
    rotation columns through the pose-corrective blendshapes and the kinematic chain."""
    frames = len(x)
    exp = x[:, :e]
    pose = np.zeros((frames, len(FLAME_JOINTS), 3))
    pose[:, kept] = x[:, e:].reshape(frames, len(kept), 3)
    verts, v_posed, rot, joints, world, trans, blended = model._forward(base, exp, pose)
    w = model.weights
    # expression: v = M (T + E ψ + …) + Σ w (t − W J), with J = Jreg (T + E ψ)
    exp_dirs = model.shapedirs[:, :, FLAME_MAX_SHAPE:FLAME_MAX_SHAPE + e]  # (V, 3, E)
    joint_dirs = np.einsum("jv,vdk->jdk", model.j_regressor, exp_dirs)  # (J, 3, E)
    d_trans = np.empty((frames,) + joint_dirs.shape)
    d_trans[:, 0] = joint_dirs[0]
    for j in range(1, len(model.parents)):
        p = model.parents[j]
        d_trans[:, j] = np.einsum("tab,bk->tak", world[:, p], joint_dirs[j] - joint_dirs[p]) + d_trans[:, p]
    d_offset = d_trans - np.einsum("tjab,jbk->tjak", world, joint_dirs)
    jac_exp = np.einsum("tvab,vbk->tvak", blended, exp_dirs) + np.einsum("vj,tjak->tvak", w, d_offset)
    # rotations: forward-mode through the chain, one column per kept joint and axis
    n = 3 * len(kept)
    d_rot = np.zeros((frames, n, len(FLAME_JOINTS), 3, 3))
    local = _rodrigues_derivative(pose[:, kept], rot[:, kept])  # (T, K, 3, 3, 3)
    for i, j in enumerate(kept):
        d_rot[:, 3 * i:3 * i + 3, j] = local[:, i]
    d_world, d_tr = np.zeros_like(d_rot), np.zeros((frames, n, len(FLAME_JOINTS), 3))
    d_world[:, :, 0] = d_rot[:, :, 0]
    for j in range(1, len(model.parents)):
        p = model.parents[j]
        d_world[:, :, j] = d_world[:, :, p] @ rot[:, None, j] + world[:, None, p] @ d_rot[:, :, j]
        d_tr[:, :, j] = np.einsum("tnab,tb->tna", d_world[:, :, p], joints[:, j] - joints[:, p]) + d_tr[:, :, p]
    d_off = d_tr - np.einsum("tnjab,tjb->tnja", d_world, joints)
    d_feature = d_rot[:, :, 1:].reshape(frames, n, POSE_FEATURES)
    d_posed = (d_feature @ model._posedirs_rows).reshape(frames, n, FLAME_VERTICES, 3)
    skinned = np.einsum("tnjab,tvb->tnjva", d_world, v_posed)
    jac_pose = (np.einsum("vj,tnjva->tnva", w, skinned) + np.einsum("tvab,tnvb->tnva", blended, d_posed)
                + np.einsum("vj,tnja->tnva", w, d_off))
    jac = np.concatenate([jac_exp.reshape(frames, 3 * FLAME_VERTICES, e),
                          np.moveaxis(jac_pose, 1, -1).reshape(frames, 3 * FLAME_VERTICES, n)], axis=2)
    return (verts - target).reshape(frames, -1), jac
