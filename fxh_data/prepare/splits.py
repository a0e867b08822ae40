"""Named split presets over sample (subject, sentence id) pairs (docs/facts.md §3).

A preset is a ``SplitPreset``: its name (the manifest's key), its split names and a rule that
places one (subject, sentence) pair in one of them or in none. Each corpus returns the presets
that apply to its samples (``Corpus.split_presets``), built from the rules here or its own:
BIWI's protocols (``FACEXHUBERT``, ``CODETALKER``) for BIWI-named sequences, VOCA's split
(``VOCASET``, which FaceFormer and its successors follow) for VOCASET's twelve subjects; a corpus
that may hold both (the trainers' layout) keeps BIWI's presets off VOCASET's subjects
(``SplitPreset.excluding``). A dataset's manifest lists the corpus' presets that place at least
one sample.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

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

Rule = Callable[[str, int], "str | None"]  # (subject, sentence id ≥ 1) → the split's name, or None: in none


@dataclass(frozen=True)
class SplitPreset:
    """``name``: the manifest's key for it; ``splits``: its split names, in the manifest's order;
    ``rule``: where a (subject, sentence) pair goes (one of ``splits``, or None)."""

    name: str
    splits: tuple[str, ...]
    rule: Rule

    def excluding(self, subjects: Iterable[str]) -> SplitPreset:
        """The same preset, placing none of ``subjects``' samples."""
        left_out = frozenset(subjects)
        rule = self.rule
        return SplitPreset(self.name, self.splits, lambda s, n: None if s in left_out else rule(s, n))


def faceXhubert_split(subject: str, sentence: int) -> str | None:
    """FaceXHuBERT's BIWI protocol: every subject; train 1–36 and 41–76, val 37–38 and 77–78,
    test 39–40 and 79–80."""
    n = (sentence - 1) % 40 + 1
    return "train" if n <= 36 else "val" if n <= 38 else "test"


def codetalker_split(subject: str, sentence: int) -> str | None:
    """FaceFormer's BIWI protocol: emotional sequences only (ids 41–80 ⇔ e01–e40); train
    e01–e32, val e33–e36 on the six training subjects; test-A = those subjects × e37–e40,
    test-B = the other subjects × e37–e40."""
    if sentence <= 40:
        return None
    n = sentence - 40
    seen = subject in CODETALKER_TRAIN_SUBJECTS
    if n >= 37:
        return "test-A" if seen else "test-B"
    if not seen:
        return None
    return "train" if n <= 32 else "val"


def vocaset_split(subject: str, sentence: int) -> str | None:
    """VOCA's config_parser split: train subjects × sentences 1–40; val and test subjects × 21–40;
    nobody else."""
    name = _VOCASET_SPLIT.get(subject)
    if name is None or not 1 <= sentence <= 40 or (name != "train" and sentence <= 20):
        return None
    return name


FACEXHUBERT = SplitPreset("faceXhubert", ("train", "val", "test"), faceXhubert_split)
CODETALKER = SplitPreset("codetalker", ("train", "val", "test-A", "test-B"), codetalker_split)
VOCASET = SplitPreset("vocaset", ("train", "val", "test"), vocaset_split)
BIWI_PRESETS = (FACEXHUBERT, CODETALKER)  # for corpora of BIWI-named sequences
BUILT_IN = {p.name: p for p in (*BIWI_PRESETS, VOCASET)}  # a dataset's presets by name, its corpus not installed


def make_splits(preset: SplitPreset, samples: Iterable[tuple[str, str, int | None]]) -> dict[str, list[str]]:
    """(key, subject, sentence) triples → {split name: [keys in the given order]}; a sample
    without a sentence id is in none of a preset's splits."""
    out: dict[str, list[str]] = {n: [] for n in preset.splits}
    for key, subject, sentence in samples:
        name = None if sentence is None else preset.rule(subject, sentence)
        if name is not None:
            out[name].append(key)
    return out


def splits_for(samples: list[tuple[str, str, int | None]],
               presets: tuple[SplitPreset, ...]) -> dict[str, dict[str, list[str]]]:
    """Every one of ``presets`` that places at least one of the samples (all of them when none
    does), by name."""
    splits = {p.name: make_splits(p, samples) for p in presets}
    used = {p: s for p, s in splits.items() if any(s.values())}
    return used or splits


def default_preset(samples: list[tuple[str, str, int | None]], presets: tuple[SplitPreset, ...]) -> str | None:
    """The name of the first of ``presets`` that places a sample (``faceXhubert`` for BIWI,
    ``vocaset`` for VOCASET); None for a corpus without presets."""
    return next(iter(splits_for(samples, presets)), None)
