"""The files a prediction reads and writes, shared by the offline (``fxh_model.inference.predict``)
and the streaming (``fxh_model.inference.stream``) paths: the recording named as a pipe or the
standard input, the header of the (T, V, 3) float32 ``.npy`` written as frames come, and the
folder of one mesh per frame (``--frames``).
"""

from __future__ import annotations

import os
import stat

import numpy as np

from fxh_data.exports.animation import write_mesh_frames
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


def write_npy_header(f, frames: int, n_vertices: int) -> None:
    """The header of a (frames, n_vertices, 3) float32 C-order .npy, written at ``f``'s position;
    numpy leaves room in it for the first axis to grow, so that a header with a larger frame count
    later fits in place."""
    np.lib.format.write_array_header_1_0(f, {"descr": np.lib.format.dtype_to_descr(np.dtype(np.float32)),
                                             "fortran_order": False, "shape": (frames, n_vertices, 3)})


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
