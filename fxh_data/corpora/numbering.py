"""The one frame-numbering rule every reader follows (BIWI's ``.vl`` tars, mesh folders, table
rows, VOCASET's index, mesh sequences).

Any consecutive run of frame numbers is a sequence, whatever its first number: 1 (BIWI), 0
(Blender, Maya and most Python exports: ``name_000000.obj``; VOCASET's index keys) or any other
(capture numbering, Multiface/meshtalk ``000102.obj``). Frames are taken in number order; the
first number is recorded in the manifest (``first_frame``). A run with gaps is refused, the
gaps named by their numbers: "frames 102–141: 117, 120–122 missing".
"""

from __future__ import annotations

from collections.abc import Iterable

from fxh_data.errors import InputError

MAX_FRAME_NUMBER = 999_999_999  # nine digits: what a file name's frame number may have
MAX_GAPS_SHOWN = 5  # gaps a message names; more are counted


def _span(lo: int, hi: int) -> str:
    return str(lo) if lo == hi else f"{lo}–{hi}"


def frame_run(numbers: Iterable[int], source: str) -> int:
    """The first frame number of the distinct ``numbers`` of one sequence's frames, where they
    are a consecutive run of integers from 0 to ``MAX_FRAME_NUMBER``; InputError (reason
    'unreadable', naming ``source``) otherwise: for gaps, the run's span and up to
    ``MAX_GAPS_SHOWN`` gaps by their numbers, the rest counted. The cost is that of sorting the
    numbers given: a frame numbered 20,000,000 beside frame 1 builds no range."""
    ordered = sorted(numbers)
    if not ordered:
        raise InputError(source, "no frames in the sequence", "unreadable")
    bad = next((n for n in (ordered[0], ordered[-1]) if not 0 <= n <= MAX_FRAME_NUMBER), None)
    if bad is not None:
        raise InputError(source, f"frame number {bad} is not from 0 to {MAX_FRAME_NUMBER}", "unreadable")
    gaps = [(a + 1, b - 1) for a, b in zip(ordered, ordered[1:], strict=False) if b - a > 1]
    if gaps:
        shown = ", ".join(_span(lo, hi) for lo, hi in gaps[:MAX_GAPS_SHOWN])
        more = len(gaps) - MAX_GAPS_SHOWN
        rest = f" and {more} more gap{'s' if more > 1 else ''}" if more > 0 else ""
        raise InputError(source, f"frames {_span(ordered[0], ordered[-1])}: {shown}{rest} missing", "unreadable")
    return ordered[0]
