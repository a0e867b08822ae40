"""Preview renders: mesh sequences → an MP4 with the sequence's audio, and a PNG contact sheet.

Rendered headless on the CPU with pyrender through EGL (Mesa's software rasteriser where there
is no GPU); the MP4 is encoded by the ffmpeg that imageio-ffmpeg bundles (H.264 yuv420p, AAC
audio, the index at the front of the file so that a browser starts playing while it loads), so
nothing has to be installed system-wide beyond Mesa's EGL. With a ground truth and a
prediction the panels are: ground truth | prediction | prediction coloured by the per-vertex
error ‖pred − gt‖ (raw units, one colour scale for the whole sequence, shown in a colour bar).

The camera is fixed for the whole sequence: it looks at the template along its area-weighted
mean face normal (a face mask's outward direction), upright from lips to upper face on the BIWI
topology and along +y on any other (FLAME's convention), at a distance that fits every frame.

``preview`` is ``fxh-data preview``: a prepared dataset's sample and/or a prediction, with the
sample's audio or a recording, into the MP4 and its contact sheet.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from typing import TYPE_CHECKING

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")  # before anything imports OpenGL

import numpy as np

from fxh_data.corpora.biwi import BIWI_VERTICES
from fxh_data.errors import UsageError
from fxh_data.io.atomic import write_bytes
from fxh_data.prepare.align import SAMPLE_RATE, samples_for

if TYPE_CHECKING:
    from fxh_data.dataset.reader import Sample

LABEL_H = 32  # label strip above each panel, pixels
MIN_PANEL = 96  # pixels: the smallest square panel that holds its label and colour bar
DEFAULT_PANEL = 384  # pixels
BACKGROUND = (255, 255, 255)
COLORMAP = "inferno"
SHEET_FRAMES = 8
FASTSTART = ["-movflags", "+faststart"]  # the index ('moov') before the media, so a browser plays while loading


@dataclass
class Panel:
    """One column of the preview: (T, V, 3) raw-unit frames, and per-vertex scalars (T, V) shown
    as colours (the error panel) or None for plain shading."""

    label: str
    frames: np.ndarray
    scalars: np.ndarray | None = None
    scale: float = 0.0  # colour scale maximum for ``scalars``


def camera_pose(template: np.ndarray, faces: np.ndarray, frames: list[np.ndarray], yfov: float
                ) -> tuple[np.ndarray, float]:
    """(4, 4) camera-to-world pose (OpenGL convention: the camera looks along its −z) and the
    radius of the frames' bounding sphere (raw units)."""
    import trimesh

    mesh = trimesh.Trimesh(template, faces, process=False)
    view = (mesh.face_normals * mesh.area_faces[:, None]).sum(0)
    view = view / np.linalg.norm(view)
    if len(template) == BIWI_VERTICES:
        from fxh_data.assets import biwi_region

        up = template[biwi_region("fdd")].mean(0) - template[biwi_region("lve")].mean(0)
    else:
        up = np.array([0.0, 1.0, 0.0])
    up = up - view * (up @ view)
    if np.linalg.norm(up) < 1e-9:  # looking straight along the up axis
        up = np.cross(view, [1.0, 0.0, 0.0])
    up = up / np.linalg.norm(up)
    right = np.cross(up, view)
    lo = np.min([f.min(axis=(0, 1)) for f in frames], axis=0)
    hi = np.max([f.max(axis=(0, 1)) for f in frames], axis=0)
    centre = (lo + hi) / 2
    radius = np.linalg.norm(hi - lo) / 2
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = right, up, view
    pose[:3, 3] = centre + view * (radius / np.tan(yfov / 2) * 0.95)
    return pose, float(radius)


class Renderer:
    """Renders one mesh of a fixed topology at a time, from a fixed camera."""

    def __init__(self, faces: np.ndarray, pose: np.ndarray, radius: float, size: int, yfov: float) -> None:
        import pyrender

        self.pyrender = pyrender
        self.faces = np.asarray(faces)
        self.size = size
        self.scene = pyrender.Scene(bg_color=[c / 255 for c in BACKGROUND] + [1.0], ambient_light=[0.25] * 3)
        self.scene.add(pyrender.PerspectiveCamera(yfov=yfov, znear=radius * 0.05), pose=pose)
        self.scene.add(pyrender.DirectionalLight(intensity=3.0), pose=pose)
        self.renderer = pyrender.OffscreenRenderer(size, size)
        self.grey = pyrender.MetallicRoughnessMaterial(baseColorFactor=[0.78, 0.76, 0.74, 1.0], metallicFactor=0.0,
                                                       roughnessFactor=0.7, doubleSided=True)

    def render(self, vertices: np.ndarray, colors: np.ndarray | None = None) -> np.ndarray:
        """(V, 3) vertices, optional (V, 4) uint8 vertex colours → (size, size, 3) uint8."""
        import trimesh

        mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), self.faces, process=False)
        if colors is not None:
            mesh.visual.vertex_colors = colors
        # pyrender uses vertex colours only under its own default material (white), hence None
        node = self.scene.add(self.pyrender.Mesh.from_trimesh(mesh, material=self.grey if colors is None else None,
                                                              smooth=True))
        try:
            color, _ = self.renderer.render(self.scene)
        finally:
            self.scene.remove_node(node)
        return np.ascontiguousarray(color[..., :3])

    def close(self) -> None:
        self.renderer.delete()


def colour_map(values: np.ndarray, scale: float) -> np.ndarray:
    """(…,) scalars in [0, scale] → (…, 4) uint8 RGBA through matplotlib's ``inferno``."""
    from matplotlib import colormaps

    return colormaps[COLORMAP](np.clip(values / max(scale, 1e-12), 0, 1), bytes=True)


def _label(image: np.ndarray, text: str, bar_scale: float | None = None) -> np.ndarray:
    """A white strip above ``image`` with ``text``; with ``bar_scale``, a colour bar 0…scale."""
    from PIL import Image, ImageDraw, ImageFont

    h, w, _ = image.shape
    strip = Image.new("RGB", (w, LABEL_H), BACKGROUND)
    draw = ImageDraw.Draw(strip)
    font = ImageFont.load_default(size=15)
    draw.text((6, 8), text, fill=(0, 0, 0), font=font)
    if bar_scale is not None:
        x0, x1 = w // 2, w - 44
        ramp = colour_map(np.linspace(0, bar_scale, x1 - x0), bar_scale)[None, :, :3].repeat(12, 0)
        strip.paste(Image.fromarray(np.ascontiguousarray(ramp)), (x0, 10))
        draw.text((x0 - 12, 8), "0", fill=(0, 0, 0), font=font)
        draw.text((x1 + 4, 8), f"{bar_scale:.2g}", fill=(0, 0, 0), font=font)
    return np.concatenate([np.asarray(strip), image], axis=0)


def _frame(renderer: Renderer, panels: list[Panel], t: int) -> np.ndarray:
    tiles = []
    for p in panels:
        colors = None if p.scalars is None else colour_map(p.scalars[t], p.scale)
        tiles.append(_label(renderer.render(p.frames[t], colors), p.label, p.scale if p.scalars is not None else None))
    return np.concatenate(tiles, axis=1)


def make_panels(gt: np.ndarray | None, pred: np.ndarray | None, unit: str = "raw units") -> list[Panel]:
    """The panels for a ground truth, a prediction or both (truncated to the shorter, as the
    metrics do), with the error panel when both exist."""
    if gt is None and pred is None:
        raise UsageError("nothing to preview: give a ground truth, a prediction or both")
    if gt is None or pred is None:
        return [Panel("ground truth" if pred is None else "prediction", gt if pred is None else pred)]
    t = min(len(gt), len(pred))
    gt, pred = gt[:t], pred[:t]
    err = np.linalg.norm(np.asarray(pred, np.float64) - gt, axis=-1)
    return [Panel("ground truth", gt), Panel("prediction", pred),
            Panel(f"error, {unit}", pred, err, float(err.max()))]


def write_preview(out: str, panels: list[Panel], faces: np.ndarray, template: np.ndarray, fps: float,
                  audio: np.ndarray | None, sample_rate: int = SAMPLE_RATE, size: int = DEFAULT_PANEL,
                  sheet: str | None = None, progress: bool = True) -> dict:
    """Render ``panels`` to ``out`` (.mp4, H.264 + AAC when ``audio`` is given: (N,) float32) and
    ``sheet`` (.png: SHEET_FRAMES frames spread over the sequence). Both written atomically.
    ``size``: pixels of one square panel (a multiple of 16). Returns what was written."""
    import imageio_ffmpeg
    import soundfile as sf
    from PIL import Image

    from fxh_data.progress import bar

    if size % 16 or not MIN_PANEL <= size:
        raise UsageError(f"panel size {size}: a multiple of 16 (H.264 macro blocks) of at least {MIN_PANEL} pixels "
                         "(the label and the colour bar)")
    n = len(panels[0].frames)
    yfov = np.pi / 7
    pose, radius = camera_pose(template, faces, [p.frames for p in panels], yfov)
    renderer = Renderer(faces, pose, radius, size, yfov)
    picks = set(np.linspace(0, n - 1, min(SHEET_FRAMES, n)).round().astype(int).tolist())
    tiles: dict[int, np.ndarray] = {}
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    tmp_dir = tempfile.mkdtemp(prefix=".fxh-preview-", dir=os.path.dirname(os.path.abspath(out)))
    try:
        wav = None
        if audio is not None:
            wav = os.path.join(tmp_dir, "audio.wav")
            sf.write(wav, np.asarray(audio, np.float32), sample_rate, subtype="FLOAT")
        partial = os.path.join(tmp_dir, "video.mp4")
        width, height = size * len(panels), size + LABEL_H
        writer = imageio_ffmpeg.write_frames(partial, (width, height), fps=fps, codec="libx264", quality=7,
                                             macro_block_size=16, audio_path=wav,
                                             audio_codec="aac" if wav else None,
                                             output_params=FASTSTART + (["-shortest"] if wav else []),
                                             ffmpeg_log_level="error")
        writer.send(None)  # start ffmpeg
        try:
            for t in bar(iterable=range(n), desc="render", unit="frame", disable=not progress):
                frame = _frame(renderer, panels, t)
                writer.send(frame)
                if t in picks:
                    tiles[t] = frame
        finally:
            writer.close()
            renderer.close()
        os.replace(partial, out)
        written = {"video": out, "frames": n, "fps": fps, "seconds": n / fps, "size": [width, height],
                   "panels": [p.label for p in panels], "audio": audio is not None}
        if any(p.scalars is not None for p in panels):
            written["error_max"] = max(p.scale for p in panels if p.scalars is not None)
        if sheet:
            write_bytes(sheet, _png(contact_sheet(tiles, n, fps, 4 if len(panels) == 1 else 2), Image))
            written["sheet"] = sheet
        return written
    finally:
        for name in os.listdir(tmp_dir):
            os.remove(os.path.join(tmp_dir, name))
        os.rmdir(tmp_dir)


@dataclass(frozen=True)
class Preview:
    """What ``preview`` wrote: ``written``, ``write_preview``'s record (``fxh-data preview
    --json``), and ``unit``, the name of the raw unit the error colour scale is in."""

    written: dict
    unit: str


def recording(path: str | None, sample: Sample | None, frames: int, fps: int) -> np.ndarray | None:
    """The audio under ``frames`` frames at ``fps``: the recording ``path`` (any wav/flac, decoded
    to 16 kHz mono) where given, else the sample's, padded with silence or cut to the frames'
    ⌊T·16000/fps⌋ samples; (N,) float32, or None with neither."""
    from fxh_data.io.audio import decode_audio

    if path:
        if not os.path.isfile(path):
            raise UsageError(f"{path}: no such recording (a wav or flac file)")
        with open(path, "rb") as f:
            audio = decode_audio(f.read(), path)[0]
    elif sample is not None:
        audio = np.asarray(sample.audio)
    else:
        return None
    n = samples_for(frames, fps)
    return np.pad(audio, (0, max(0, n - len(audio))))[:n]


def preview(dataset: str, out: str, key: str | None = None, npy: str | None = None, subject: str | None = None,
            audio: str | None = None, size: int = DEFAULT_PANEL, force: bool = False,
            progress: bool = True) -> Preview:
    """Render the sample ``key``, the (T, V, 3) raw-unit prediction ``npy`` or both side by side
    (with the error panel) of a prepared ``dataset`` to ``out`` (.mp4 appended if missing) and
    its contact sheet ``out``.png, with the recording ``audio`` or else the sample's. The camera
    frames ``subject``'s template (default: the sample's, else the first). Files are new unless
    ``force``, never an input."""
    from fxh_data.dataset.reader import PreparedDataset, require_vertices
    from fxh_data.exports.animation import dataset_space
    from fxh_data.exports.sequences import check_outputs, file_named, shown

    ds = PreparedDataset(dataset)
    if not (key or npy):
        raise UsageError("give --key (a sample), --npy (a prediction) or both (side by side, with the error)")
    require_vertices(ds, "preview")
    seq = shown(ds, key, npy, subject)
    fps = ds.manifest.fps
    space = dataset_space(ds.manifest, seq.subject)  # the colour bar's unit: the shown subject's
    unit = "raw units" if space is None else space.unit
    panels = make_panels(seq.truth, seq.prediction, unit)
    sound = recording(audio, seq.sample, len(panels[0].frames), fps)
    video = file_named(out, "mp4")
    sheet = video[:-4] + ".png"
    check_outputs(ds, (video, sheet), force, (npy, audio))
    return Preview(write_preview(video, panels, ds.faces, ds.template(seq.subject, raw=True), fps, sound, size=size,
                                 sheet=sheet, progress=progress), unit)


def contact_sheet(tiles: dict[int, np.ndarray], n: int, fps: float, columns: int) -> np.ndarray:
    """Frames (index → image) at half size in a grid, each labelled with its number and time."""
    from PIL import Image

    cells = []
    for t in sorted(tiles):
        h, w, _ = tiles[t].shape
        half = np.asarray(Image.fromarray(tiles[t]).resize((w // 2, h // 2), Image.LANCZOS))
        cells.append(_label(half, f"frame {t + 1} of {n}  ({t / fps:.2f} s)"))
    blank = np.full_like(cells[0], 255)
    cells += [blank] * (-len(cells) % columns)
    rows = [np.concatenate(cells[i:i + columns], axis=1) for i in range(0, len(cells), columns)]
    return np.concatenate(rows, axis=0)


def _png(image: np.ndarray, Image) -> bytes:
    import io

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", optimize=True)
    return buf.getvalue()
