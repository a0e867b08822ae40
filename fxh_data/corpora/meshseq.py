"""Generic per-frame mesh sequences, for corpora and users that ship meshes instead of ``.vl``.

Layout (below the given folder or inside an archive):

- frames: ``<S>/<seq>/<name><N>.{vtk,obj,ply}`` (N, the last number in the file name, orders
  the frames: any consecutive run, 0-, 1- or N-based, ``fxh_data.corpora.numbering``) or one archive
  per sequence, ``<S>/<seq>.tar``;
- templates: ``templates/<S>.{obj,ply,vtk}``;
- audio: ``audio/<S>_<seq>.{wav,flac}``.

``<seq>`` follows BIWI's naming ('01'…'40' neutral, 'e01'…'e40' emotional); ``<S>`` is any
name of letters and digits. Vertex order and count are kept exactly as stored.
"""

from __future__ import annotations

import re

import numpy as np

from fxh_data.corpora import AUDIO, FRAME, SEQUENCE, TEMPLATE, Corpus, Entry, Unknown, register, valid_sequence_name
from fxh_data.io.mesh import read_mesh
from fxh_data.prepare.splits import BIWI_PRESETS

_NAME = r"[A-Za-z][A-Za-z0-9]*"
_TEMPLATE = re.compile(rf"(?:^|/)templates/({_NAME})\.(?:obj|ply|vtk)$", re.I)
_AUDIO = re.compile(rf"(?:^|/)audio/({_NAME})_([^/_]+)(?:_cut)?\.(?:wav|flac)$", re.I)
_SEQUENCE = re.compile(rf"(?:^|/)({_NAME})/([^/]+)\.(?:tar|tgz|tar\.gz)$")
# Frame numbers have 1 to 9 digits: a longer one is no frame number (and no giant int).
_LOOSE_FRAME = re.compile(rf"(?:^|/)({_NAME})/([^/]+)/[^/]*?(?<!\d)(\d{{1,9}})\.(?:obj|ply|vtk)$", re.I)
_FRAME = re.compile(r"(?<!\d)(\d{1,9})\.(?:obj|ply|vtk)$", re.I)


@register
class MeshSequences(Corpus):
    name = "meshseq"
    layout = "mesh sequences (<S>/<seq>/*.vtk|obj|ply, audio/<S>_<seq>.wav|flac, templates/<S>.obj|ply|vtk)"
    split_presets = BIWI_PRESETS

    def classify(self, path: str) -> Entry | Unknown | None:
        if m := _TEMPLATE.search(path):
            return Entry(TEMPLATE, m[1])
        if m := _AUDIO.search(path):
            return self._seq(m[1], m[2]) or Entry(AUDIO, m[1], m[2])
        if m := _SEQUENCE.search(path):
            return self._seq(m[1], m[2]) or Entry(SEQUENCE, m[1], m[2])
        if m := _LOOSE_FRAME.search(path):
            return self._seq(m[1], m[2]) or Entry(FRAME, m[1], m[2], int(m[3]))
        return None

    @staticmethod
    def _seq(subject: str, seq: str) -> Unknown | None:
        if not valid_sequence_name(seq):
            return Unknown(f"unknown sequence name {seq!r} for {subject} (expected 01–40 or e01–e40)")
        return None

    def frame_number(self, member: str) -> int | None:
        m = _FRAME.search(member)
        return int(m[1]) if m else None

    def decode_frame(self, data: bytes, source: str) -> np.ndarray:
        verts, _ = read_mesh(data, source, faces=False)
        return verts.astype(np.float32)
