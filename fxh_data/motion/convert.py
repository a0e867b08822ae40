"""Whole datasets from one representation into another, through a rig or the FLAME model:
``decode_dataset`` (weights or parameters → vertices) and ``fit_dataset`` (vertices → a rig's
weights or FLAME parameters, each frame's residual recorded), both written by
``fxh_data.prepare.derive.derive_dataset`` (``fxh-data decode`` and ``fxh-data fit`` call them)."""

from __future__ import annotations

import os
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np

from fxh_data.dataset.reader import PreparedDataset
from fxh_data.dataset.records import Derivation, Manifest
from fxh_data.errors import InputError, UsageError
from fxh_data.motion.channels import CUSTOM, WEIGHT_RANGE, channel_set_of
from fxh_data.motion.representation import (
    FLAME,
    FLAME_KEPT_DEFAULT,
    FLAME_MAX_EXP,
    FLAME_MAX_SHAPE,
    PARAMETERS,
    WEIGHTS,
    Representation,
)
from fxh_data.prepare.derive import derive_dataset

SOURCE_REPRESENTATION = "source_representation"  # the decode derivation's option: what the source held (JSON)
FIT_BLAS_THREADS = 1  # BLAS threads during a FLAME fit (threadpoolctl): more only spin on a busy machine


@dataclass(frozen=True)
class Output:
    """Where a conversion writes and how: the folder ``out``, ``force`` (replace fxh's dataset
    there), shard-writing ``jobs`` and ``progress`` bars."""

    out: str
    force: bool = False
    jobs: int = 1
    progress: bool = False


@dataclass(frozen=True)
class Converted:
    """A conversion's result: the source's and the written ``representation``s, the written
    dataset's ``manifest`` and, for a fit, every frame's ``residual`` (RMS over the vertices, the
    rig's or model's units) in sample order."""

    source: Representation
    representation: Representation
    manifest: Manifest
    residual: np.ndarray | None = None

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.manifest.samples)


def rig_topology(path: str) -> str:
    """A decoded dataset's topology name: the rig's, 'rig:' and its file or folder name without suffix."""
    return "rig:" + os.path.splitext(os.path.basename(os.path.normpath(path)))[0]


def decode_dataset(dataset: str, output: Output, rig: str | None = None, flame: str | None = None) -> Converted:
    """The weights dataset ``dataset`` decoded through ``rig`` (channels matched by name), or its
    FLAME parameters through the model ``flame`` (each subject's shape), as a vertex dataset."""
    ds = PreparedDataset(dataset)
    rep = ds.manifest.motion
    if rep.kind == WEIGHTS:
        if rig is None:
            raise UsageError(f"{dataset} holds weights ({rep.describe()}): decode them with --rig")
        from fxh_data.motion.rig import load_rig

        loaded = load_rig(rig).ordered(rep.channels)  # the dataset's channels by name, in its order
        out_rep = Representation.vertices_of(loaded.vertices, topology=rig_topology(rig))
        file, sha256, faces = rig, loaded.sha256, loaded.faces
        neutral = loaded.neutral.astype(np.float64)

        def transform(sample):
            return loaded.decode(sample.motion)

        def template(subject):
            return neutral
    elif rep.kind == PARAMETERS:
        if flame is None:
            raise UsageError(f"{dataset} holds FLAME parameters ({rep.describe()}): decode them with --flame")
        from fxh_data.motion.flame import load_flame

        model = load_flame(flame)
        out_rep = Representation.vertices_of(len(model.v_template), topology=FLAME)
        file, sha256, faces = flame, model.sha256, model.faces
        rest = np.zeros((1, rep.width), np.float32)  # a frame at rest: no expression, every joint at 0

        def transform(sample):  # each subject's own head (its shape coefficients), the mean head for shape 0
            return model.decode(sample.motion, rep, ds.shape(sample.subject))

        def template(subject):
            return model.decode(rest, rep, ds.shape(subject))[0]
    else:
        raise UsageError(f"{dataset} holds vertices already ({rep.describe()}); decode turns weights or "
                         "parameters into vertices")
    derivation = Derivation(operation="decode", source_manifest_sha256=ds.manifest.manifest_sha256,
                            file=file, sha256=sha256, options={SOURCE_REPRESENTATION: rep.to_json()})
    result = derive_dataset(ds, output.out, out_rep, transform, derivation, template=template, faces=faces,
                            force=output.force, jobs=output.jobs, progress=output.progress)
    return Converted(rep, out_rep, result.manifest)


@dataclass(frozen=True)
class FlameFitOptions:
    """What a FLAME fit writes (None: as the dataset was decoded from, else the default): ``exp``
    coefficients, the ``pose_joints`` fitted, per-subject ``shape`` coefficients, the ``version``
    (default: the model file's)."""

    exp: int | None = None
    pose_joints: tuple[str, ...] | None = None
    shape: int | None = None
    version: str | None = None


@dataclass(frozen=True)
class _Fit:
    """What derive_dataset needs for one kind of fit: the output ``representation``, the
    ``transform`` (sample → (motion (T, C), residual (T,))), the ``derivation``, each subject's
    ``shapes`` (None: none kept), and the BLAS threads the fit runs on (``blas``: None, as set)."""

    representation: Representation
    transform: Callable
    derivation: Derivation
    shapes: Callable | None = None
    blas: int | None = None

    def limit(self):
        if self.blas is None:
            return nullcontext()
        from threadpoolctl import threadpool_limits

        return threadpool_limits(self.blas, user_api="blas")


def fit_dataset(dataset: str, output: Output, rig: str | None = None, flame: str | None = None, *,
                l2: float = 0.0, smooth: float = 0.0, flame_options: FlameFitOptions = FlameFitOptions()) -> Converted:
    """The vertex dataset ``dataset`` fitted to ``rig``'s weights (bounded to [0, 1], ``l2`` and
    ``smooth`` penalties: ``fxh_data.motion.fit.fit_weights``) or to the FLAME model ``flame``'s
    parameters (``fit_flame``), each frame's residual in the written manifest's derivation."""
    ds = PreparedDataset(dataset)
    rep = ds.manifest.motion
    if not rep.is_vertices:
        raise UsageError(f"{dataset} holds {rep.describe()}; fit turns vertices into "
                         f"{'weights' if rig else 'FLAME parameters'}")
    fit = _rig_fit(ds, dataset, rig, l2, smooth) if rig else _flame_fit(ds, dataset, flame, flame_options)
    with fit.limit():
        result = derive_dataset(ds, output.out, fit.representation, fit.transform, fit.derivation,
                                shapes=fit.shapes, force=output.force, jobs=output.jobs, progress=output.progress)
    m = result.manifest
    residual = np.concatenate([np.asarray(r, np.float64) for r in m.derivation.residual.values()] or [np.empty(0)])
    return Converted(rep, fit.representation, m, residual)


def _rig_fit(ds: PreparedDataset, dataset: str, path: str, l2: float, smooth: float) -> _Fit:
    from fxh_data.motion.fit import fit_weights
    from fxh_data.motion.rig import load_rig

    rep = ds.manifest.motion
    rig = load_rig(path)
    if rig.vertices != rep.vertices:
        raise InputError(rig.source, f"a rig of {rig.vertices} vertices; the frames of {dataset} have "
                         f"{rep.vertices}", "unreadable")
    _same_topology(rig.source, rig.faces, rig.vertices, ds, dataset)
    known = channel_set_of(rig.names)
    if known.name != CUSTOM:  # the weights of a known set in its canonical order, whatever the rig's
        rig = rig.ordered(known.names)

    def transform(sample):
        fit = fit_weights(rig, ds.to_raw(sample.subject, sample.vertices, sample.framestats).astype(np.float32),
                          l2=l2, smooth=smooth, bounds=WEIGHT_RANGE)
        return fit.weights, fit.residual

    derivation = Derivation(operation="fit", source_manifest_sha256=ds.manifest.manifest_sha256, file=path,
                            sha256=rig.sha256, options={"l2": l2, "smooth": smooth, "bounds": list(WEIGHT_RANGE)})
    return _Fit(Representation.weights_of(rig.names, known.name, WEIGHT_RANGE), transform, derivation)


def _flame_fit(ds: PreparedDataset, dataset: str, path: str, opts: FlameFitOptions) -> _Fit:
    from fxh_data.motion.flame import FLAME_VERTICES, fit_flame, load_flame

    rep = ds.manifest.motion
    model = load_flame(path)
    if rep.vertices != FLAME_VERTICES:
        raise InputError(path, f"FLAME's topology has {FLAME_VERTICES} vertices; the frames of {dataset} "
                         f"have {rep.vertices}", "unreadable")
    _same_topology(path, model.faces, FLAME_VERTICES, ds, dataset)
    was = _decoded_from(ds)

    def option(name: str, default):  # given, else as decoded from, else the default
        return getattr(opts, name) if getattr(opts, name) is not None else getattr(was, name) if was else default

    version = opts.version or (was.version if was else "2020" if model.chumpy else "2023")
    out_rep = Representation.flame(version, option("exp", FLAME_MAX_EXP), option("pose_joints", FLAME_KEPT_DEFAULT),
                                   option("shape", FLAME_MAX_SHAPE))
    shapes = {s: _shape_of(model, ds.template(s, raw=True), out_rep.shape) for s in ds.subjects}

    def transform(sample):
        vertices = ds.to_raw(sample.subject, sample.vertices, sample.framestats)
        fit = fit_flame(model, vertices, out_rep, shapes[sample.subject] if out_rep.shape else None)
        return fit.params, fit.residual

    derivation = Derivation(operation="fit", source_manifest_sha256=ds.manifest.manifest_sha256, file=path,
                            sha256=model.sha256, options={"exp": out_rep.exp, "pose_joints": list(out_rep.pose_joints),
                                                          "shape": out_rep.shape, "version": version})
    return _Fit(out_rep, transform, derivation, shapes=shapes.__getitem__ if out_rep.shape else None,
                blas=FIT_BLAS_THREADS)


def _decoded_from(ds: PreparedDataset) -> Representation | None:
    """The FLAME parameters representation ``ds`` was decoded from (decode records it), else None."""
    d = ds.manifest.derivation
    recorded = d.options.get(SOURCE_REPRESENTATION) if d is not None and d.operation == "decode" else None
    if recorded is None:
        return None
    was = Representation.from_json(recorded, f"{ds.folder}: derivation.options.{SOURCE_REPRESENTATION}")
    return was if was.kind == PARAMETERS else None


def _shape_of(model, template: np.ndarray, count: int) -> np.ndarray | None:
    """A subject's (count,) float32 shape coefficients: least squares of its rest mesh ``template``
    (V, 3), metres, less the model's mean head, on the first ``count`` shape directions."""
    if not count:
        return None
    dirs = model.shapedirs[:, :, :count].reshape(-1, count)
    return np.linalg.lstsq(dirs, (np.asarray(template, np.float64) - model.v_template).reshape(-1),
                           rcond=None)[0].astype(np.float32)


def _same_topology(label: str, faces, vertices: int, ds: PreparedDataset, dataset: str) -> None:
    """InputError naming ``label`` when ``faces`` (F, 3) of a mesh of ``vertices`` are not ``ds``'s
    triangles (where both have some)."""
    if faces is not None and len(ds.faces) and _triangles(faces) != _triangles(ds.faces):
        raise InputError(label, f"another topology of {vertices} vertices: its triangles are not those of "
                         f"{dataset}", "unreadable")


def _triangles(faces) -> set[tuple[int, ...]]:
    """A mesh's triangles as a set, each its vertex indices sorted: the same topology whatever the
    order of faces or of a face's corners."""
    return set(map(tuple, np.sort(np.asarray(faces, np.int64), axis=1).tolist()))
