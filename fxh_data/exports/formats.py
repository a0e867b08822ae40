"""The formats of ``fxh-data export``, one table (as trimesh's ``exchange/export.py`` keeps its
exporters): each ``ExportFormat`` names the format, its writer, what ``-o`` names and the files
written beside it, and how its result line reads. The command's ``--format`` choices, its help
and its result lines come from ``EXPORTS``; a new format is one entry and its writer.

A writer returns a frozen dataclass whose fields, in order, are the ``--json`` object
(``dataclasses.asdict``). A whole-dataset writer takes the ``ExportRequest``; a one-sequence
writer takes the ``OneSequence`` to write (the sample ``--key`` or the prediction ``--npy``, in
the corpus' raw units) and the path to write: for a ``FILE`` format ``-o`` with ``.<name>``
appended where missing, every file it writes (that one and its ``companions``) checked first as
new (or ``--force``), outside the dataset and none of the inputs; for a ``FOLDER`` format ``-o``
itself (the writer claims it, ``fxh_data.io.outdir.OutputFolder``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fxh_data.corpora import CorpusSpace
from fxh_data.dataset.reader import PreparedDataset, require_vertices
from fxh_data.errors import UsageError
from fxh_data.exports.trainers import DEFAULT_WAV_SUBTYPE, FACEFORMER, FULL, LayoutWritten, export_faceformer

FOLDER, FILE = "folder", "file"  # what -o names


@dataclass(frozen=True)
class ExportRequest:
    """What ``fxh-data export`` was asked (its options): the dataset folder and ``-o``; for one
    sequence the sample ``key`` or the prediction ``npy`` (a (T, V, 3) raw-unit .npy) and
    ``subject``, whose raw template is the rest mesh; ``force`` (replace existing files) and
    ``half`` (EXR half floats), ``targets`` (glb: the morph targets of a vertex sequence's basis,
    None: as few as ``gltf.BASIS_TOLERANCE`` allows), ``rig`` (usd/glb of a weights dataset: the
    rig, ``motion.rig.load_rig``, whose blend shapes its channels drive); for the trainers' layout
    ``naming``, ``trainer``, ``audio``, ``wav_subtype`` (``export_faceformer``) and ``progress`` (a progress bar)."""

    dataset: str
    out: str
    key: str | None = None
    npy: str | None = None
    subject: str | None = None
    force: bool = False
    half: bool = True
    targets: int | None = None
    rig: str | None = None
    naming: str | None = None
    trainer: str | None = None
    audio: str = FULL
    wav_subtype: str = DEFAULT_WAV_SUBTYPE
    progress: bool = True


@dataclass(frozen=True)
class OneSequence:
    """What a one-sequence writer writes: ``frames`` (T, V, 3) float in the corpus' raw units, on
    ``ds``'s topology (``ds.faces``); ``subject``, whose raw template (``ds.template(subject,
    raw=True)``) is the rest mesh; ``space``, the subject's units and axes (None: not declared);
    and the ``request``."""

    ds: PreparedDataset
    frames: np.ndarray
    subject: str
    space: CorpusSpace | None
    request: ExportRequest


@dataclass(frozen=True)
class ExportFormat:
    """One format: ``name`` (``--format NAME``, and a ``FILE`` format's suffix); ``summary``, its
    words in ``--format``'s help (formats with the same one are named together: ``pc2/mdd point
    cache``); ``output``, what ``-o`` names (``FOLDER`` or ``FILE``); ``companions``, the suffixes
    of the files a ``FILE`` format writes beside ``-o``'s stem (``(".obj",)``); ``write``, the
    writer (whole dataset: ``(ExportRequest) → result``; one sequence: ``(OneSequence, path) →
    result``); ``line``, the result as the line the command prints; ``whole_dataset``;
    ``suffix``, a ``FILE`` format's file suffix where it is not its name (``livelink``: ``csv``);
    ``channels``: it writes a dataset of weights (or parameters) too, not only one of vertices."""

    name: str
    summary: str
    output: str
    companions: tuple[str, ...]
    write: Callable[..., Any]
    line: Callable[[Any], str]
    whole_dataset: bool = False
    suffix: str | None = None
    channels: bool = False

    @property
    def extension(self) -> str:
        """A ``FILE`` format's file suffix, without the dot: ``suffix``, else the name."""
        return self.suffix or self.name

    def files(self, path: str) -> tuple[str, ...]:
        """A ``FILE`` format's files for the path ``-o`` becomes: it, then its companions."""
        stem = path[:-len(self.extension) - 1]
        return (path, *(stem + suffix for suffix in self.companions))


@dataclass(frozen=True)
class CacheWritten:
    """A point cache and its rest mesh (OBJ); ``blender``: ``animation.blender_import``'s axes."""

    format: str
    cache: str
    rest_mesh: str
    frames: int
    fps: int
    points: int
    blender: dict[str, str | int]


@dataclass(frozen=True)
class FramesWritten:
    """One mesh per frame in ``folder``: ``files``, in frame order."""

    format: str
    folder: str
    frames: int
    files: list[str]


@dataclass(frozen=True)
class TextureWritten:
    """A vertex animation texture, its JSON sidecar and companion mesh (.glb), then the sidecar's
    record (``vat.write_vat``): frames, vertices, fps, width × height pixels, rows a frame, half
    or float pixels, the offsets' bounds (x, y, z) in ``units`` and ``axes``; frame t's row is
    ``frame_v_step`` · t along V from TEXCOORD_1, in the direction ``frame_v_sign[importer]``
    (+1 glTF and Unreal, −1 Blender and Unity)."""

    format: str
    texture: str
    sidecar: str
    mesh: str
    frames: int
    vertices: int
    fps: float
    width: int
    height: int
    rows_per_frame: int
    pixel_type: str
    bounds_min: list[float]
    bounds_max: list[float]
    units: str
    axes: str
    content: str
    compression: str
    frame_v_step: float
    frame_v_sign: dict[str, int]


@dataclass(frozen=True)
class UsdWritten:
    """A USD stage (``usd.write_usd_points``): ``prim`` the default prim, frames at time codes
    0…T−1 at ``fps`` time codes a second, ``units`` (``m``: metersPerUnit 1, upAxis Y) and
    ``axes``; ``blend_shapes``: the UsdSkel blend shapes' names (empty: time-sampled points)."""

    format: str
    stage: str
    prim: str
    frames: int
    vertices: int
    fps: float
    units: str
    axes: str
    blend_shapes: list[str]


@dataclass(frozen=True)
class MorphWritten:
    """A glTF 2.0 morph-target animation (``gltf.morph_glb_bytes``): ``targets`` morph targets
    (``basis``: a vertex sequence's singular vectors, ``channels``: a rig's blend shapes), the
    reconstruction's ``max_error`` and ``rms_error`` over vertices and frames in ``units``."""

    format: str
    glb: str
    frames: int
    vertices: int
    fps: float
    targets: int
    basis: str
    max_error: float
    rms_error: float
    units: str
    axes: str


@dataclass(frozen=True)
class LiveLinkCsvWritten:
    """A Live Link Face CSV take (``livelink.write_live_link_csv``): ``frames`` at ``fps``, the 52
    ARKit weights matched by name, and the head and eye ``rotations`` the data had (the others
    written as zero)."""

    format: str
    table: str
    frames: int
    fps: float
    rotations: list[str]


def _trainers_layout(request: ExportRequest) -> LayoutWritten:
    return export_faceformer(request.dataset, request.out, request.naming, progress=request.progress,
                             wav_subtype=request.wav_subtype, audio=request.audio, trainer=request.trainer)


def _write_cache(fmt: str) -> Callable[[OneSequence, str], CacheWritten]:
    def write(seq: OneSequence, path: str) -> CacheWritten:
        from fxh_data.exports.animation import blender_import, write_cache
        from fxh_data.io.mesh import write_obj

        obj = path[:-len(fmt) - 1] + ".obj"
        fps = seq.ds.manifest.fps
        write_cache(path, seq.frames, fps)
        write_obj(obj, seq.ds.template(seq.subject, raw=True), seq.ds.faces)
        return CacheWritten(fmt, path, obj, len(seq.frames), fps, seq.frames.shape[1], blender_import(seq.space))

    return write


def _write_frames(fmt: str) -> Callable[[OneSequence, str], FramesWritten]:
    def write(seq: OneSequence, folder: str) -> FramesWritten:
        from fxh_data.exports.animation import write_mesh_frames

        paths = write_mesh_frames(seq.frames, seq.ds.faces, folder, fmt)
        return FramesWritten(fmt, folder, len(paths), paths)

    return write


def _write_texture(seq: OneSequence, path: str) -> TextureWritten:
    from fxh_data.exports.vat import write_vat

    stem = os.path.splitext(path)[0]
    meta = write_vat(path, seq.frames, seq.ds.template(seq.subject, raw=True), seq.ds.faces, seq.ds.manifest.fps,
                     half=seq.request.half, space=seq.space)
    return TextureWritten("exr", path, f"{stem}.json", f"{stem}.glb", **meta)


def _channel_rig(seq: OneSequence):
    """The rig (``--rig``, in the dataset's channel order, matched by name) whose blend shapes a
    weights dataset's ``seq.frames`` (T, C) drive; None for vertex data. One line where the rig
    is missing, has no triangles, or given for vertex data."""
    from fxh_data.motion.representation import WEIGHTS
    from fxh_data.motion.rig import load_rig

    motion, rig = seq.ds.manifest.motion, seq.request.rig
    if motion.kind != WEIGHTS:
        if rig is not None:
            raise UsageError(f"--rig: {seq.ds.folder} holds {motion.kind}, not weights: its frames are written as "
                             "they are")
        return None
    if rig is None:
        raise UsageError(f"{seq.ds.folder}: {motion.describe()}; give --rig RIG, the blend shapes they drive")
    loaded = load_rig(rig).ordered(motion.channels)
    if loaded.faces is None:
        raise UsageError(f"{loaded.source}: the rig has no triangles to make a mesh of")
    return loaded


RIG_UNITS, RIG_AXES = "the rig's units", "the rig's axes"


def _write_usd(seq: OneSequence, path: str) -> UsdWritten:
    from fxh_data.exports.usd import write_usd_blend_shapes, write_usd_points
    from fxh_data.exports.vat import GLTF_AXES

    fps = seq.ds.manifest.fps
    rig = _channel_rig(seq)
    if rig is not None:
        meta = write_usd_blend_shapes(path, rig.neutral, rig.deltas, seq.ds.manifest.motion.channels, seq.frames,
                                      rig.faces, fps, None)
        return UsdWritten("usd", path, meta["prim"], meta["frames"], meta["vertices"], meta["fps"], RIG_UNITS,
                          RIG_AXES, meta["blend_shapes"])
    meta = write_usd_points(path, seq.frames, seq.ds.template(seq.subject, raw=True), seq.ds.faces, fps, seq.space)
    axes = "the corpus' raw axes (not known)" if seq.space is None else GLTF_AXES
    return UsdWritten("usd", path, meta["prim"], meta["frames"], meta["vertices"], meta["fps"], meta["units"], axes,
                      meta["blend_shapes"])


def _write_glb(seq: OneSequence, path: str) -> MorphWritten:
    from fxh_data.exports.gltf import basis, channels, morph_glb_bytes
    from fxh_data.exports.vat import GLTF_AXES, to_gltf
    from fxh_data.io.atomic import write_bytes

    fps = float(seq.ds.manifest.fps)
    rig = _channel_rig(seq)
    if rig is not None:
        anim = channels(rig.neutral, rig.deltas, seq.frames, seq.ds.manifest.motion.channels)
        write_bytes(path, morph_glb_bytes(anim, rig.faces, fps))
        return MorphWritten("glb", path, len(anim.weights), rig.vertices, fps, len(anim.targets), "channels", 0.0, 0.0,
                            RIG_UNITS, RIG_AXES)
    raw_to_out = to_gltf(seq.space)
    rest = seq.ds.template(seq.subject, raw=True) @ raw_to_out.T
    anim = basis(np.asarray(seq.frames, np.float64) @ raw_to_out.T, rest, seq.request.targets)
    write_bytes(path, morph_glb_bytes(anim, seq.ds.faces, fps))
    units = "raw units" if seq.space is None else "unitless" if seq.space.metres is None else "m"
    axes = "the corpus' raw axes (not known)" if seq.space is None else GLTF_AXES
    return MorphWritten("glb", path, len(anim.weights), anim.base.shape[0], fps, len(anim.targets), "basis",
                        anim.max_error, anim.rms_error, units, axes)


def _write_live_link(seq: OneSequence, path: str) -> LiveLinkCsvWritten:
    from fxh_data.exports.livelink import live_link_columns, write_live_link_csv
    from fxh_data.motion.channels import LIVE_LINK_ROTATIONS, names_in
    from fxh_data.motion.representation import WEIGHTS

    motion = seq.ds.manifest.motion
    if motion.kind != WEIGHTS:
        raise UsageError(f"{seq.ds.folder}: livelink writes ARKit-52 weights, and this dataset's motion is "
                         f"{motion.describe()} (fxh-data fit makes a weights dataset of it with a rig)")
    source = seq.request.npy or f"{seq.ds.folder} sample {seq.request.key}"
    frames = write_live_link_csv(path, live_link_columns(seq.frames, motion.channels, source), seq.ds.manifest.fps)
    return LiveLinkCsvWritten("livelink", path, frames, seq.ds.manifest.fps,
                              list(names_in(motion.channels, LIVE_LINK_ROTATIONS)))


def _layout_line(r: LayoutWritten) -> str:
    left = f"; {r.left_out.count} {r.left_out.what} left out ({r.naming} names)" if r.left_out else ""
    clipped = f"; {r.clipped_samples} audio samples clipped to full scale" if r.clipped_samples else ""
    audio = "whole recordings" if r.audio == FULL else "aligned audio"
    layout = f"{r.trainer}'s layout in {r.folder}" if r.trainer else "faceformer layout"
    return (f"exported {r.sequences} sequences of {r.subjects} subjects to {r.out} ({layout}, {r.naming} names, "
            f"{r.fps} fps, {r.wav_subtype} wavs, {audio}): wav/, vertices_npy/, {r.templates}, templates/, "
            f"regions/{left}{clipped}")


def _cache_line(w: CacheWritten) -> str:
    b = w.blender
    return (f"wrote {w.cache} ({w.frames} frames at {w.fps} fps, {w.points} points, raw units) and its rest mesh "
            f"{w.rest_mesh}; in Blender: import the OBJ with Forward Axis {b['forward']}, Up Axis {b['up']}, add a "
            f"Mesh Cache modifier with Frame Start {b['frame_start']}, set the scene to {w.fps} fps")


def _frames_line(w: FramesWritten) -> str:
    return f"wrote {w.frames} .{w.format} frames (raw units) to {w.folder}"


def _texture_line(w: TextureWritten) -> str:
    return (f"wrote {w.texture} ({w.width}x{w.height} {w.pixel_type}, {w.frames} frames, {w.rows_per_frame} rows a "
            f"frame, offsets in {w.units}), {w.sidecar} and the companion mesh {w.mesh} ({w.units}; axes {w.axes}); "
            f"frame t at TEXCOORD_1 + (0, ±t·{w.rows_per_frame}/{w.height}): "
            + ", ".join(f"{'+' if s > 0 else '−'} in {name}" for name, s in w.frame_v_sign.items()))


def _usd_line(w: UsdWritten) -> str:
    shapes = f"{len(w.blend_shapes)} UsdSkel blend shapes" if w.blend_shapes else "time-sampled points"
    return (f"wrote {w.stage} ({w.prim}: {w.frames} frames of {w.vertices} vertices, {shapes}, {w.fps:g} time codes "
            f"a second, units {w.units}; axes {w.axes})")


def _glb_line(w: MorphWritten) -> str:
    how = (f"a basis of the sequence, reconstruction error max {w.max_error:.3g}, RMS {w.rms_error:.3g} {w.units}"
           if w.basis == "basis" else "one per channel")
    return (f"wrote {w.glb} ({w.frames} frames at {w.fps:g} fps, {w.vertices} vertices, {w.targets} morph targets: "
            f"{how}; axes {w.axes})")


def _live_link_line(w: LiveLinkCsvWritten) -> str:
    rotations = ", ".join(w.rotations) if w.rotations else "none"
    return (f"wrote {w.table} ({w.frames} frames at {w.fps:g} fps, Live Link Face's CSV of the 52 ARKit weights; "
            f"head and eye rotations: {rotations})")


EXPORTS: dict[str, ExportFormat] = {f.name: f for f in (
    ExportFormat(FACEFORMER, "the trainers' layout of the whole dataset", FOLDER, (), _trainers_layout, _layout_line,
                 whole_dataset=True),
    ExportFormat("pc2", "point cache", FILE, (".obj",), _write_cache("pc2"), _cache_line),
    ExportFormat("mdd", "point cache", FILE, (".obj",), _write_cache("mdd"), _cache_line),
    ExportFormat("obj", "one mesh per frame", FOLDER, (), _write_frames("obj"), _frames_line),
    ExportFormat("ply", "one mesh per frame", FOLDER, (), _write_frames("ply"), _frames_line),
    ExportFormat("exr", "vertex animation texture", FILE, (".json", ".glb"), _write_texture, _texture_line),
    ExportFormat("usd", "USD stage", FILE, (), _write_usd, _usd_line, channels=True),
    ExportFormat("glb", "glTF morph-target animation", FILE, (), _write_glb, _glb_line, channels=True),
    ExportFormat("livelink", "Live Link Face CSV of ARKit-52 weights", FILE, (), _write_live_link, _live_link_line,
                 suffix="csv", channels=True),
)}


def export(request: ExportRequest, fmt: str) -> Any:
    """Write ``request`` as the format ``fmt`` (a key of ``EXPORTS``); returns the writer's result."""
    if fmt not in EXPORTS:
        raise UsageError(f"unknown export format {fmt!r}; choose one of {', '.join(EXPORTS)}")
    if EXPORTS[fmt].whole_dataset:
        return EXPORTS[fmt].write(request)
    return _export_one(request, EXPORTS[fmt])


def export_sequence(dataset: str, fmt: str, out: str, key: str | None = None, npy: str | None = None,
                    subject: str | None = None, force: bool = False, half: bool = True,
                    targets: int | None = None, rig: str | None = None) -> Any:
    """One sequence in the corpus' raw units: the sample ``key`` or the (T, V, 3) prediction
    ``npy`` (exactly one), as the one-sequence format ``fmt`` of ``EXPORTS``: a point cache
    (pc2/mdd: the file ``out``, the suffix appended if missing) with its rest mesh (``subject``'s
    raw template, default the sample's, else the first; OBJ beside it), one mesh per frame
    (obj/ply: into the folder ``out``), or a vertex animation texture (exr: half floats unless not
    ``half``, with its .json sidecar and .glb mesh), a USD stage (usd: time-sampled points) or a
    glTF morph-target animation (glb: ``targets`` basis vectors, None: as few as its error bound
    allows; a weights dataset's with ``rig``: its blend shapes, one per channel). Files are new
    unless ``force``, never the inputs. Returns the writer's result (``fxh-data export --json``:
    ``dataclasses.asdict``)."""
    sequences = [name for name, f in EXPORTS.items() if not f.whole_dataset]
    if fmt not in sequences:
        raise UsageError(f"unknown sequence format {fmt!r}; choose one of {', '.join(sequences)}")
    return _export_one(ExportRequest(dataset, out, key, npy, subject, force, half, targets, rig), EXPORTS[fmt])


def _export_one(request: ExportRequest, fmt: ExportFormat) -> Any:
    from fxh_data.exports.animation import dataset_space
    from fxh_data.exports.sequences import check_outputs, file_named, shown

    ds = PreparedDataset(request.dataset)
    if not fmt.channels:
        require_vertices(ds, f"export --format {fmt.name}")
    if bool(request.key) == bool(request.npy):
        raise UsageError("give exactly one of --key (a sample) or --npy (a prediction)")
    seq = shown(ds, request.key, request.npy, request.subject)
    frames = seq.truth if seq.prediction is None else seq.prediction
    one = OneSequence(ds, frames, seq.subject, dataset_space(ds.manifest, seq.subject), request)
    if fmt.output == FOLDER:
        return fmt.write(one, request.out)
    path = file_named(request.out, fmt.extension)
    check_outputs(ds, fmt.files(path), request.force, (request.npy,))
    return fmt.write(one, path)
