"""VOCASET as distributed (FACTS.md §7), read from its folder:

- ``data_verts.npy``: every frame of every sequence, (N, 5023, 3), 60 fps, FLAME topology,
  metres; memory-mapped, never loaded whole;
- ``subj_seq_to_idx.pkl``: subject → ``sentenceNN`` → frame number → row of ``data_verts.npy``;
- ``raw_audio_fixed.pkl``: subject → ``sentenceNN`` → {``audio``: samples, ``sample_rate``: Hz};
- ``templates.pkl``: subject → (5023, 3) neutral template;
- the FLAME topology as a ``.ply`` the user adds (e.g. VOCA's ``FLAME_sample.ply``), anywhere
  below the folder: ``templates.pkl`` has vertices only.

The pickles are read through the restricted unpickler only. Recipes take every 2nd frame
(60 → 30 fps), starting with the first; fxh does the same in ``prepare`` (``--fps``), with the
frames in frame-number order. ``sentenceNN`` becomes sequence ``NN`` (all neutral, sentence id
NN), so keys read ``FaceTalk_170728_03272_TA_01``.
"""

from __future__ import annotations

import re

import numpy as np

from . import Entry, Unknown

SOURCE_FPS = 60
DEFAULT_FPS = 30
VERTICES = "data_verts.npy"
INDEX = "subj_seq_to_idx.pkl"
AUDIO = "raw_audio_fixed.pkl"

_SENTENCE = re.compile(r"^sentence(\d{2})$")
_TOPOLOGY = re.compile(r"\.ply$", re.I)
_TEMPLATES = re.compile(r"(?:^|/)templates\.pkl$")


def sequence_name(name: str) -> str | None:
    """'sentence07' → '07'; None for anything else (VOCASET has sentences 01–40)."""
    m = _SENTENCE.match(name)
    return m[1] if m and 1 <= int(m[1]) <= 40 else None


class VOCASET:
    name = "vocaset"
    source_fps = SOURCE_FPS
    default_fps = DEFAULT_FPS

    def classify(self, path: str) -> Entry | Unknown | None:
        base = path.rsplit("/", 1)[-1]
        if base == VERTICES:
            return Entry("verts", "")
        if base == INDEX:
            return Entry("index", "")
        if base == AUDIO:
            return Entry("audio_pickle", "")
        if _TEMPLATES.search(path):
            return Entry("templates", "")
        if _TOPOLOGY.search(base):
            return Entry("topology", "")
        return None

    def sequence_name(self, name: str) -> str | None:
        return sequence_name(name)

    def frame_number(self, member: str) -> int | None:
        return None  # sequences are rows of data_verts.npy, not archives of frames

    def decode_frame(self, data: bytes, source: str) -> np.ndarray:
        raise NotImplementedError("VOCASET stores its frames as rows of data_verts.npy")
