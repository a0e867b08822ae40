"""Named split presets over sample (subject, sentence id) pairs (docs/facts.md §3).

Each corpus names the presets that apply to it (``Corpus.split_presets``). The BIWI protocols
(``faceXhubert``, ``codetalker``) place every subject except VOCASET's; ``vocaset`` (VOCA's
split, which FaceFormer and its successors follow) places VOCASET's twelve subjects only. A
dataset's manifest lists the corpus' presets that place at least one sample.
"""

from __future__ import annotations

from collections.abc import Iterable

CODETALKER_TRAIN_SUBJECTS = ("F2", "F3", "F4", "M3", "M4", "M5")
VOCASET_SUBJECTS = {
    "train": ("FaceTalk_170728_03272_TA", "FaceTalk_170904_00128_TA", "FaceTalk_170725_00137_TA",
              "FaceTalk_170915_00223_TA", "FaceTalk_170811_03274_TA", "FaceTalk_170913_03279_TA",
              "FaceTalk_170904_03276_TA", "FaceTalk_170912_03278_TA"),
    "val": ("FaceTalk_170811_03275_TA", "FaceTalk_170908_03277_TA"),
    "test": ("FaceTalk_170809_00138_TA", "FaceTalk_170731_00024_TA"),
}
GIVEN_SPLIT = "given"  # the preset of the splits a corpus' records name (a table's split column), listed first
_VOCASET_SPLIT = {s: name for name, subjects in VOCASET_SUBJECTS.items() for s in subjects}


def _faceXhubert(subject: str, sentence: int) -> str | None:
    # All subjects; train 1–36 and 41–76, val 37–38 and 77–78, test 39–40 and 79–80.
    if subject in _VOCASET_SPLIT:
        return None
    n = (sentence - 1) % 40 + 1
    return "train" if n <= 36 else "val" if n <= 38 else "test"


def _codetalker(subject: str, sentence: int) -> str | None:
    # Emotional only (ids 41–80 ⇔ e01–e40); train e01–e32, val e33–e36 on the six training
    # subjects; test-A = those subjects × e37–e40, test-B = the other eight × e37–e40.
    if sentence <= 40 or subject in _VOCASET_SPLIT:
        return None
    n = sentence - 40
    seen = subject in CODETALKER_TRAIN_SUBJECTS
    if n >= 37:
        return "test-A" if seen else "test-B"
    if not seen:
        return None
    return "train" if n <= 32 else "val"


def _vocaset(subject: str, sentence: int) -> str | None:
    # VOCA's config_parser split: train subjects × sentences 1–40; val and test subjects × 21–40.
    name = _VOCASET_SPLIT.get(subject)
    if name is None or not 1 <= sentence <= 40 or (name != "train" and sentence <= 20):
        return None
    return name


_RULES = {"faceXhubert": (_faceXhubert, ("train", "val", "test")),
          "codetalker": (_codetalker, ("train", "val", "test-A", "test-B")),
          "vocaset": (_vocaset, ("train", "val", "test"))}


def make_splits(preset: str, samples: Iterable[tuple[str, str, int]]) -> dict[str, list[str]]:
    """(key, subject, sentence) triples → {split name: [keys in the given order]}; a sample
    without a sentence id is in none of a preset's splits."""
    rule, names = _RULES[preset]
    out: dict[str, list[str]] = {n: [] for n in names}
    for key, subject, sentence in samples:
        name = None if sentence is None else rule(subject, sentence)
        if name is not None:
            out[name].append(key)
    return out


def splits_for(samples: list[tuple[str, str, int]], presets: tuple[str, ...]) -> dict[str, dict[str, list[str]]]:
    """Every one of ``presets`` that places at least one of the samples (all of them when none
    does)."""
    splits = {p: make_splits(p, samples) for p in presets}
    used = {p: s for p, s in splits.items() if any(s.values())}
    return used or splits


def default_preset(samples: list[tuple[str, str, int]], presets: tuple[str, ...]) -> str | None:
    """The first of ``presets`` that places a sample (``faceXhubert`` for BIWI, ``vocaset`` for
    VOCASET); None for a corpus without presets."""
    return next(iter(splits_for(samples, presets)), None)
