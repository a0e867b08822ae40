"""BIWI 3D Audiovisual Corpus (B3D(AC)^2) as distributed (docs/facts.md §1).

- tracked frames: ``faces/<S>/<seq>.tar`` (also a ``.tgz`` beside it), members
  ``[<seq>/]frame_NNN.vl`` numbered from 1; or those tars already extracted to
  ``faces/<S>/<seq>/frame_NNN.vl``;
- templates: ``<S>.obj`` in ``faces/`` (FaceXHuBERT) or ``rigid_scans/`` (CodeTalker, FaceFormer);
- audio: ``audio/<S>_<seq>_cut.wav`` (the other wavs beside them are not used).

The paths may sit anywhere below a given folder or inside ``faces0N.tgz`` / ``rest.tgz`` /
``scans0N.tgz``: only the tail of the path is matched.
"""

from __future__ import annotations

import re

import numpy as np

from fxh_data.corpora import (
    AUDIO,
    FRAME,
    SEQUENCE,
    TEMPLATE,
    Corpus,
    CorpusSpace,
    Entry,
    Unknown,
    register,
    valid_sequence_name,
)
from fxh_data.io.vl import decode_vl
from fxh_data.prepare.splits import BIWI_PRESETS

BIWI_VERTICES = 23370  # the tracked face's vertex count (docs/facts.md §1)
SUBJECTS = tuple([f"F{i}" for i in range(1, 9)] + [f"M{i}" for i in range(1, 7)])

# Emotional sequences absent from the distributed corpus (CodeTalker issue #63).
KNOWN_GAPS = (("F1", "e20"), ("F3", "e02"), ("F3", "e03"), ("M2", "e20"),
              *(("M1", f"e{i:02d}") for i in range(1, 21)))

_SEQUENCE = re.compile(r"(?:^|/)faces/([^/]+)/([^/]+)\.(tar|tgz|tar\.gz)$")
_LOOSE_FRAME = re.compile(r"(?:^|/)faces/([^/]+)/([^/]+)/frame_([^/]*)\.vl$")
_TEMPLATE = re.compile(r"(?:^|/)(?:faces|rigid_scans)/([^/]+)\.obj$")
_AUDIO = re.compile(r"(?:^|/)audio/([^/_]+)_([^/_]+)_cut\.wav$")
_FRAME = re.compile(r"(?:^|/)frame_(\d{1,9})\.vl$")  # longer numbers are no frame (and no giant int)


def _check(subject: str, seq: str | None, path: str) -> Unknown | None:
    if subject not in SUBJECTS:
        return Unknown(f"unknown BIWI subject {subject!r} (expected F1–F8, M1–M6)")
    if seq is not None and not valid_sequence_name(seq):
        return Unknown(f"unknown BIWI sequence {seq!r} (expected 01–40 or e01–e40)")
    return None


@register
class BIWI(Corpus):
    name = "biwi"
    layout = "BIWI as distributed (faces/<S>/<seq>.tar, audio/<S>_<seq>_cut.wav, <S>.obj)"
    # The frames are in the scanner's camera coordinates (y down, z away from the camera): CodeTalker
    # rotates them by π about x into the Y-up, +Z-facing template FaceFormer ships (fxh's BIWI topology).
    space = CorpusSpace("mm", 1e-3, up="-Y", front="-Z")
    topology = "biwi"  # 23,370 vertices (docs/facts.md §1)
    split_presets = BIWI_PRESETS

    def classify(self, path: str) -> Entry | Unknown | None:
        if m := _SEQUENCE.search(path):
            return _check(m[1], m[2], path) or Entry(SEQUENCE, m[1], m[2])
        if m := _LOOSE_FRAME.search(path):
            if not m[3].isdigit() or len(m[3]) > 9:
                return Unknown(f"frame name {'frame_' + m[3][:20]!r} is not numbered (1 to 9 digits)")
            return _check(m[1], m[2], path) or Entry(FRAME, m[1], m[2], int(m[3]))
        if m := _TEMPLATE.search(path):
            return _check(m[1], None, path) or Entry(TEMPLATE, m[1])
        if m := _AUDIO.search(path):
            return _check(m[1], m[2], path) or Entry(AUDIO, m[1], m[2])
        return None

    def frame_number(self, member: str) -> int | None:
        m = _FRAME.search(member)
        return int(m[1]) if m else None

    def decode_frame(self, data: bytes, source: str) -> np.ndarray:
        return decode_vl(data, source)
