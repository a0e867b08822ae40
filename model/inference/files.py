"""The files a prediction reads and writes, shared by the offline (``fxh_model.inference.predict``)
and the streaming (``fxh_model.inference.stream``) paths: the recording named as a pipe or the
standard input, the header of the (T, V, 3) float32 ``.npy`` written as frames come, and the
folder of one mesh per frame (``--frames``).

A weights or parameters model's prediction is two files: ``<stem>.npy``, (T, C) float32 in the
model's channel order, and beside it ``<stem>.channels.json`` (``channels_file``), the model's
representation as the manifest records it (``Representation.to_json``: "kind", "channels" — the C
names, column by column — and "channel_set" and "range", or FLAME's "model", "version", "exp",
"pose_joints", "shape"). ``fxh-eval --predictions`` reads the names from it and matches the columns
to the dataset's channels by name (``read_channels``; for another model's (T, C) files, a sidecar
``{"channels": [names…]}`` is enough).
"""

from __future__ import annotations

import json
import os
import stat

import numpy as np

from fxh_data.errors import DatasetError, InputError
from fxh_data.exports.animation import write_mesh_frames
from fxh_data.io.archive import open_regular
from fxh_data.io.atomic import write_json
from fxh_data.io.outdir import OutputFolder

STDIN = "-"  # the recording named as the standard input (fxh-predict --stream -)


def is_pipe(audio_path: str) -> bool:
    """Whether ``audio_path`` is a recording a stream reads once from a pipe: ``STDIN`` when the
    standard input is a pipe or a file, or a path that is a pipe (a FIFO, /dev/stdin of a shell
    pipeline). Never a device or a terminal."""
    try:
        st = os.fstat(0) if audio_path == STDIN else os.stat(audio_path)
    except OSError:  # no standard input, no such path
        return False
    return stat.S_ISFIFO(st.st_mode) or audio_path == STDIN and stat.S_ISREG(st.st_mode)


CHANNELS_SUFFIX = ".channels.json"  # beside a (T, C) prediction: its channel names (module docstring)
MAX_SIDECAR_BYTES = 1 << 20  # a channel sidecar read: far more than any set's names


def write_npy_header(f, frames: int, frame_shape: tuple[int, ...]) -> None:
    """The header of a (frames, *frame_shape) float32 C-order .npy ((V, 3) vertices or (C,)
    channels a frame), written at ``f``'s position; numpy leaves room in it for the first axis to
    grow, so that a header with a larger frame count later fits in place."""
    np.lib.format.write_array_header_1_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.float32)),
                                             "fortran_order": False, "shape": (frames, *frame_shape)})


def channels_file(npy: str) -> str:
    """The channel sidecar of a (T, C) prediction ``<stem>.npy``: ``<stem>.channels.json``."""
    return os.path.splitext(npy)[0] + CHANNELS_SUFFIX


def write_channels(npy: str, motion: dict) -> str:
    """Write ``npy``'s sidecar (atomically): ``motion``, the model's representation JSON."""
    path = channels_file(npy)
    write_json(path, motion)
    return path


def read_channels(npy: str) -> tuple[str, ...] | None:
    """The channel names of the (T, C) prediction ``npy``, from its sidecar; None where it has none.
    DatasetError (one line, naming the sidecar) for one that is unreadable, too large, or whose
    "channels" is not a list of distinct names."""
    path = channels_file(npy)
    if not os.path.lexists(path):
        return None
    try:
        with open_regular(path) as f:
            data = f.read(MAX_SIDECAR_BYTES + 1)
    except InputError as exc:
        raise DatasetError(f"{path}: {exc.message}; a channel sidecar is a JSON file") from None
    except OSError as exc:
        raise DatasetError(f"{path}: unreadable channel sidecar ({exc.strerror or exc})") from None
    if len(data) > MAX_SIDECAR_BYTES:
        raise DatasetError(f"{path}: more than {MAX_SIDECAR_BYTES} bytes: not a channel sidecar")
    try:
        names = json.loads(data).get("channels")
    except (ValueError, AttributeError):
        names = None
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise DatasetError(f"{path}: not a channel sidecar: expected a JSON object whose \"channels\" lists the "
                           "names of the prediction's columns")
    return tuple(names)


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
