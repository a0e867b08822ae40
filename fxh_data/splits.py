"""Named split presets over sample (subject, sentence id) pairs (FACTS.md §3)."""

from __future__ import annotations

from typing import Iterable

PRESETS = ("faceXhubert", "codetalker")
DEFAULT_PRESET = "faceXhubert"
CODETALKER_TRAIN_SUBJECTS = ("F2", "F3", "F4", "M3", "M4", "M5")


def _faceXhubert(subject: str, sentence: int) -> str | None:
    # All subjects; train 1–36 and 41–76, val 37–38 and 77–78, test 39–40 and 79–80.
    n = (sentence - 1) % 40 + 1
    return "train" if n <= 36 else "val" if n <= 38 else "test"


def _codetalker(subject: str, sentence: int) -> str | None:
    # Emotional only (ids 41–80 ⇔ e01–e40); train e01–e32, val e33–e36 on the six training
    # subjects; test-A = those subjects × e37–e40, test-B = the other eight × e37–e40.
    if sentence <= 40:
        return None
    n = sentence - 40
    seen = subject in CODETALKER_TRAIN_SUBJECTS
    if n >= 37:
        return "test-A" if seen else "test-B"
    if not seen:
        return None
    return "train" if n <= 32 else "val"


_RULES = {"faceXhubert": (_faceXhubert, ("train", "val", "test")),
          "codetalker": (_codetalker, ("train", "val", "test-A", "test-B"))}


def split_of(preset: str, subject: str, sentence: int) -> str | None:
    return _RULES[preset][0](subject, sentence)


def make_splits(preset: str, samples: Iterable[tuple[str, str, int]]) -> dict[str, list[str]]:
    """(key, subject, sentence) triples → {split name: [keys in the given order]}."""
    rule, names = _RULES[preset]
    out: dict[str, list[str]] = {n: [] for n in names}
    for key, subject, sentence in samples:
        name = rule(subject, sentence)
        if name is not None:
            out[name].append(key)
    return out
