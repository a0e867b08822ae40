"""``fxh-predict``: a recording of any rate and length → a mesh sequence in raw units.

Memory stays bounded on long recordings: the encoder runs on windows (with context on both
sides, whose frames are discarded), the GRU carries its state from window to window, and frames
are written to a memory-mapped ``.npy`` as they come. A recording shorter than one window goes
through in one pass, exactly as in training. The fxh alignment sees the recording padded or cut to
the frames' own samples (round(N·fps/16000) frames), as in training; the upstream alignment sees
it whole, as the authors' predict script does.

The ``.npy`` is written under a temporary name unique to the process and renamed when complete:
on any error or interruption the temporary file goes and ``out`` is as it was.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from fxh_data.animation import write_mesh_frames
from fxh_data.io.atomic import temporary_name
from fxh_data.io.audio import decode_audio
from fxh_data.io.outdir import OutputFolder
from fxh_data.normalize import SubjectStats, denormalise

from .facexhubert import FaceXHuBERT, emotion_input, one_hot
from .modes import FXH

WINDOW_S = 20.0
CONTEXT_S = 2.0


def predict_file(model: FaceXHuBERT, audio_path: str, out: str, template: np.ndarray, stats: SubjectStats,
                 condition: int, emotion: int, faces: np.ndarray | None = None, frame_format: str | None = None,
                 intensity: int | None = None,
                 window_s: float = WINDOW_S, context_s: float = CONTEXT_S, progress: bool = False) -> dict:
    """Drive ``model`` (``fxh_model.checkpoint.load_run``) with the recording ``audio_path`` (any
    format libsndfile reads, any rate, channel count and length; decoded to 16 kHz mono) and write
    ``out``: a .npy of (T, V, 3) float32 in the corpus' raw units (BIWI mm), T = round(seconds ·
    fps) frames at the model's rate. ``template``: (V, 3) float32 normalised (the subject's
    ``PreparedDataset.template``), ``stats``: its ``SubjectStats`` (``PreparedDataset.stats``), which
    map the output back to raw units; ``condition``: index into ``model.cfg.subjects`` of the
    training subject whose style conditions the output; ``emotion``: index into ``model.cfg.emotions``
    (BIWI: 0 neutral, 1 expressive), ``intensity``: one of ``model.cfg.intensities`` or None.
    ``frame_format`` 'obj' or 'ply' (with ``faces``, (F, 3) int) also writes one mesh per frame into
    ``<out stem>_frames/``. ``window_s``, ``context_s``: seconds per encoder window and of context on
    each side; ``progress``: a bar on stderr, advanced a window at a time (none for one window).
    Returns {"npy": out,
    "frames": T, "seconds": T / fps, "audio": {"sample_rate", "channels", "samples"} of the
    recording as read, and "frames_dir" with ``frame_format``}. ``out`` is replaced if it exists
    (``fxh-predict`` refuses that without --force)."""
    from fxh_data.progress import bar

    if frame_format:
        check_frames_folder(frames_folder(out))
    with open(audio_path, "rb") as f:
        samples, info = decode_audio(f.read(), audio_path)
    fps = model.cfg.output_fps
    spf = model.samples_per_frame()
    frames = max(1, int(round(len(samples) / spf)))
    if model.cfg.alignment == FXH:
        need = int(round(frames * spf))
        samples = np.pad(samples, (0, max(0, need - len(samples))))[:need]
    samples = samples.astype(np.float64)
    # whole-utterance standardisation
    x = ((samples - samples.mean()) / np.sqrt(samples.var() + 1e-7)).astype(np.float32)
    device = next(model.parameters()).device
    n_subjects = len(model.cfg.subjects)
    cond = one_hot(condition, n_subjects).to(device)
    emo = emotion_input(model.cfg.emotions, model.cfg.intensities, emotion, intensity).to(device)
    tmpl = torch.from_numpy(np.asarray(template, np.float32))[None].to(device)
    window, context = max(1, int(window_s * fps)), int(context_s * fps)
    tmp = temporary_name(out)
    try:
        result = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(frames, template.shape[0], 3))
        state = None
        shown = bar(total=frames, desc="predict", unit="frame", disable=not progress or frames <= window)
        with torch.no_grad(), shown:
            for start in range(0, frames, window):
                stop = min(frames, start + window)
                lo, hi = max(0, start - context), min(frames, stop + context)
                end = len(x) if hi == frames else int(round(hi * spf))  # the last window to the recording's end
                seg = torch.from_numpy(x[int(round(lo * spf)):end])[None].to(device)
                feats = model.features(seg, hi - lo)[:, start - lo:stop - lo]
                verts, state = model.decode(feats, cond, emo, tmpl, state)
                result[start:stop] = denormalise(verts[0].cpu().numpy(), stats).astype(np.float32)
                shown.update(stop - start)
        result.flush()
        del result
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    written = {"npy": out, "frames": frames, "seconds": frames / fps, "audio": {
        "sample_rate": info.sample_rate, "channels": info.channels, "samples": info.samples}}
    if frame_format:
        written["frames_dir"] = write_frames(out, faces, frame_format)
    return written


def frames_folder(npy: str) -> str:
    """Where ``--frames`` puts one mesh per frame of ``npy``: ``<stem>_frames/`` beside it."""
    return os.path.splitext(npy)[0] + "_frames"


def check_frames_folder(folder: str) -> None:
    """Refuse now, before a long prediction, a frames folder that ``write_mesh_frames`` would
    refuse after it (one that is not new, empty or fxh's own); leave no trace of the check."""
    claimed = OutputFolder(folder, "frames").claim()
    claimed.release()
    claimed.remove_if_created()


def write_frames(npy: str, faces: np.ndarray, fmt: str) -> str:
    """One mesh file per frame of a (T, V, 3) .npy, beside it in ``<stem>_frames/``."""
    folder = frames_folder(npy)
    write_mesh_frames(np.load(npy, mmap_mode="r"), faces, folder, fmt)
    return folder
