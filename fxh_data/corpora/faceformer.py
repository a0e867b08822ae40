"""The processed layout the field's trainers read (FaceFormer, CodeTalker, SelfTalk, FaceXHuBERT,
FaceDiffuser), for users who already hold BIWI (or another corpus) in it:

- ``wav/<S>_<seq>.wav`` and ``vertices_npy/<S>_<seq>.npy`` ((T, 3V) or (T, V, 3));
- ``templates.pkl`` (FaceXHuBERT's ``templates_scaled.pkl``): {subject: (V, 3)} — read through the
  restricted unpickler only;
- ``templates/*.ply``: the topology (its faces), optional.

``<seq>`` is a sentence id (``41``, FaceXHuBERT's naming) or a sequence name (``e01``,
CodeTalker's; ``sentence01``, VOCASET's); ``<S>`` is everything before the last underscore, so
VOCASET's subject names, which hold underscores, work. Scans are taken at 25 fps unless
``--source-fps`` says otherwise (FaceFormer's VOCASET arrays are 60 fps). The arrays are taken
as this corpus' "raw" units (they are usually normalised already); fxh's recipe and its inverse
apply on top of them.
"""

from __future__ import annotations

import re

from fxh_data.corpora import (
    ARRAY,
    AUDIO,
    SUBJECT_RULE,
    TEMPLATES,
    TOPOLOGY,
    Corpus,
    Entry,
    Unknown,
    register,
    valid_sequence_name,
    valid_subject_name,
)
from fxh_data.corpora.vocaset import sequence_name as vocaset_sequence
from fxh_data.prepare.splits import BIWI_PRESETS, VOCASET, VOCASET_SUBJECTS

_AUDIO = re.compile(r"(?:^|/)wav/([^/]+)_([^/_]+)\.wav$")
_ARRAY = re.compile(r"(?:^|/)vertices_npy/([^/]+)_([^/_]+)\.npy$")
_TEMPLATES = re.compile(r"(?:^|/)templates(?:_scaled)?\.pkl$")  # FaceXHuBERT's main.py reads templates_scaled.pkl
_TOPOLOGY = re.compile(r"(?:^|/)templates/[^/]+\.ply$")


def sequence_name(token: str) -> str | None:
    """'41' → 'e01', '07' → '07', 'e01' → 'e01', 'sentence07' → '07' (VOCASET's naming); None
    when it is none of those."""
    if valid_sequence_name(token):
        return token
    if (seq := vocaset_sequence(token)) is not None:
        return seq
    if token.isdigit() and 1 <= int(token) <= 80:
        n = int(token)
        return f"{n:02d}" if n <= 40 else f"e{n - 40:02d}"
    return None


@register
class FaceFormerLayout(Corpus):
    name = "faceformer"
    layout = "the trainers' layout (wav/<S>_<seq>.wav, vertices_npy/<S>_<seq>.npy, templates.pkl)"
    # BIWI's data or VOCASET's: BIWI's presets leave VOCASET's subjects to VOCA's split
    split_presets = (*(p.excluding(s for part in VOCASET_SUBJECTS.values() for s in part) for p in BIWI_PRESETS),
                     VOCASET)

    def classify(self, path: str) -> Entry | Unknown | None:
        for pattern, kind in ((_AUDIO, AUDIO), (_ARRAY, ARRAY)):
            if m := pattern.search(path):
                seq = sequence_name(m[2])
                if not valid_subject_name(m[1]):
                    return Unknown(f"subject name {m[1]!r} is not usable ({SUBJECT_RULE})")
                if seq is None:
                    return Unknown(f"name {m[1]}_{m[2]}: the part after the last '_' is not a sentence id "
                                   "(01–80) or sequence name (01–40, e01–e40, sentence01–sentence40)")
                return Entry(kind, m[1], seq)
        if _TEMPLATES.search(path):
            return Entry(TEMPLATES, "")
        if _TOPOLOGY.search(path):
            return Entry(TOPOLOGY, "")
        return None
