"""Corpus modules: each maps the paths of a corpus as distributed to typed entries.

A corpus only has to say what a path is (``classify``) and how to decode one frame; the staging
engine in ``fxh_data.prepare`` does the reading, checking and bookkeeping for every corpus.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Protocol

import numpy as np

_SEQ = re.compile(r"^(e?)(\d{2})$")


@dataclass(frozen=True, order=True)
class SequenceId:
    """One recording: ``seq`` as the corpus names it ('01'…'40' neutral, 'e01'…'e40' emotional)."""

    subject: str
    seq: str

    @property
    def sentence(self) -> int:
        """FaceXHuBERT's sentence id: 'NN' → NN, 'eNN' → NN + 40 (1…80)."""
        m = _SEQ.match(self.seq)
        return int(m.group(2)) + (40 if m.group(1) else 0)

    @property
    def emotion(self) -> int:
        """0 neutral, 1 expressive (emotional sequences)."""
        return 1 if self.seq.startswith("e") else 0

    @property
    def key(self) -> str:
        """Sample key without dots, e.g. 'F1_41' (webdataset splits keys at the first dot)."""
        return f"{self.subject}_{self.sentence:02d}"


_SUBJECT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
SUBJECT_RULE = "letters, digits, '_' and '-', starting with a letter or digit, at most 64"


def valid_subject_name(name: str) -> bool:
    """Subject names become sample keys and shard member names: no dots (webdataset splits keys
    at the first dot), no '/' or '..', no control characters, whatever a pickle or a file name
    says."""
    return bool(_SUBJECT.match(name))


def valid_sequence_name(seq: str) -> bool:
    m = _SEQ.match(seq)
    return bool(m) and 1 <= int(m.group(2)) <= 40


@dataclass(frozen=True)
class Entry:
    """What a path in the corpus is.

    kind: 'sequence' (an archive of one sequence's frames), 'frame' (one loose frame file),
    'array' (a whole sequence as one .npy), 'template', 'templates' (a pickle of several),
    'topology' (a mesh whose faces serve templates without any), 'audio'.
    """

    kind: str
    subject: str
    seq: str = ""
    frame: int = 0

    @property
    def sequence(self) -> SequenceId:
        return SequenceId(self.subject, self.seq)


@dataclass(frozen=True)
class Unknown:
    """A path shaped like a corpus entry whose subject or sequence name is not known."""

    message: str


class Corpus(Protocol):
    name: str
    source_fps: int  # the rate its scans are stored at
    default_fps: int  # the rate recipes train at (every (source_fps // fps)-th frame is kept)

    def classify(self, path: str) -> Entry | Unknown | None:
        """What ``path`` (relative, '/'-separated) is; None for files the corpus does not use."""

    def frame_number(self, member: str) -> int | None:
        """Frame number of a member inside a sequence archive; None if it is not a frame."""

    def decode_frame(self, data: bytes, source: str) -> np.ndarray:
        """One frame → (V, 3) float32, raw units."""


def natural_key(text: str) -> tuple:
    """'M10' after 'M9'."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))


def get_corpus(name: str) -> Corpus:
    from . import biwi, faceformer, meshseq, vocaset

    corpora = {"biwi": biwi.BIWI(), "meshseq": meshseq.MeshSequences(), "faceformer": faceformer.FaceFormerLayout(),
               "vocaset": vocaset.VOCASET()}
    if name not in corpora:
        raise ValueError(f"unknown corpus {name!r}; choose one of {', '.join(corpora)}")
    return corpora[name]
