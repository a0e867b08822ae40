"""``prepare``'s options: ``PrepareOptions`` and its checks, the sources as paths, and the frame
rates filled in from the corpus (``resolve_rates``). Every check speaks with the rules and words
of ``fxh-data prepare``'s options, whose bounds are these."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace

import numpy as np

from fxh_data.corpora import (
    AXIS_RULE,
    TARGET_FRONT,
    TARGET_UP,
    UNIT_METRES,
    CorpusSpace,
    corpora,
    get_corpus,
    parse_axis,
)
from fxh_data.dataset.shards import VERTEX_ENCODINGS
from fxh_data.errors import DatasetError, UsageError
from fxh_data.prepare.normalize import RECIPES
from fxh_data.prepare.subset import FULL, REGION_INDEXING
from fxh_data.progress import MAX_JOBS

# The bounds of the options (fxh-data prepare's too): a bound keeps an absurd value from becoming
# an overflow, a giant allocation or a hang.
MAX_FPS = 1000  # frame rates above this are no scan's
MAX_TOLERANCE_S = 3600.0  # seconds of audio/scan mismatch
MAX_SHARD_BYTES = 10**12


@dataclass
class PrepareOptions:
    """What ``prepare`` makes of a corpus. Checked when made (``__post_init__``), with the rules
    and words of ``fxh-data prepare``'s options: ValueError, one line, for a value out of range,
    of the wrong type or not one of the choices."""

    corpus: str = "biwi"  # a name of ``fxh_data.corpora.corpora()``
    fps: int | None = None  # output frame rate, 1 to MAX_FPS; default: the corpus' (BIWI 25, VOCASET 30)
    source_fps: int | None = None  # the rate the scans are stored at, 1 to MAX_FPS; default: the corpus'
    recipe: str = "faceXhubert"  # one of fxh_data.prepare.normalize.RECIPES
    vertex_dtype: str = "float32"  # or 'float16' (offsets from the normalised template)
    tolerance_s: float = 0.2  # seconds, 0 to MAX_TOLERANCE_S
    allow_misaligned: bool = False
    shard_bytes: int = 512 * 10**6  # largest shard, 1 to MAX_SHARD_BYTES bytes
    jobs: int = 1  # worker processes, 1 to MAX_JOBS
    force: bool = False
    progress: bool = True
    # The corpus' space, where its files do not say it (a table's units/up/front cells override):
    # units (one of fxh_data.corpora.UNIT_METRES), up and front raw axes ('+y', '-z'…); None: the corpus'.
    units: str | None = None
    up: str | None = None
    front: str | None = None
    vertices: str | None = None  # an index file (fxh_data.prepare.subset): the vertices kept of every mesh; None: all
    regions: str | None = None  # a folder of lve.txt and fdd.txt (lip, upper-face vertices) recorded; None: none
    regions_indexing: str = FULL  # what the region lists index: 'full' (the whole mesh) or 'subset'

    def __post_init__(self) -> None:
        self.corpus = _choice("corpus", self.corpus, "corpus", list(corpora()))
        for name in ("fps", "source_fps"):
            if getattr(self, name) is not None:
                setattr(self, name, _integer(name, getattr(self, name), 1, MAX_FPS))
        self.recipe = _choice("recipe", self.recipe, "recipe", RECIPES)
        self.vertex_dtype = _choice("vertex_dtype", self.vertex_dtype, "vertex encoding", VERTEX_ENCODINGS)
        self.tolerance_s = _number("tolerance_s", self.tolerance_s, 0, MAX_TOLERANCE_S)
        self.shard_bytes = _integer("shard_bytes", self.shard_bytes, 1, MAX_SHARD_BYTES)
        self.jobs = _integer("jobs", self.jobs, 1, MAX_JOBS)
        for name in ("allow_misaligned", "force", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise UsageError(f"PrepareOptions.{name}: {getattr(self, name)!r} must be True or False")
        if self.units is not None:
            self.units = _choice("units", self.units, "unit", list(UNIT_METRES))
        for name in ("up", "front"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or parse_axis(value) is None):
                raise UsageError(f"PrepareOptions.{name}: {value!r} is not {AXIS_RULE}")
            setattr(self, name, None if value is None else parse_axis(value))
        try:
            self.space_for({})
        except ValueError as exc:
            raise UsageError(f"PrepareOptions: {exc}") from None
        for name in ("vertices", "regions"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, (str, os.PathLike)):
                raise UsageError(f"PrepareOptions.{name}: {value!r} must be a path (str or os.PathLike) or None")
            setattr(self, name, None if value is None else os.fspath(value))
        self.regions_indexing = _choice("regions_indexing", self.regions_indexing, "region indexing", REGION_INDEXING)

    def space_for(self, declared: dict[str, str]) -> CorpusSpace | None:
        """The space of a subject whose files declare ``declared`` ({"units"/"up"/"front": cell}):
        each part from its cell, else these options, else the corpus' ``space``; unitless where
        axes but no units are given, y up and front +z where units but no axes are; None where
        nothing is declared anywhere. ValueError (one line) for a bad or inconsistent declaration."""
        known = get_corpus(self.corpus).space
        given = {"units": self.units, "up": self.up, "front": self.front,
                 **{k: v for k, v in declared.items() if v}}
        if known is None and not any(given.values()):
            return None
        base = known or CorpusSpace.declared("unitless", TARGET_UP, TARGET_FRONT)
        if known is None and given["units"] is None:
            given["units"] = "unitless" if given["up"] or given["front"] else None
        return CorpusSpace.declared(given["units"] or base.unit, given["up"] or base.up, given["front"] or base.front)

    @property
    def frame_step(self) -> int:
        """Every frame_step-th scan frame is kept (after ``resolve_rates``)."""
        return self.source_fps // self.fps


def _integer(name: str, value: object, lo: int, hi: int) -> int:
    """``value`` as an int, where it is an integer (not a bool) from ``lo`` to ``hi``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise UsageError(f"PrepareOptions.{name}: {value!r} must be an integer from {lo} to {hi}")
    return int(value)


def _number(name: str, value: object, lo: float, hi: float) -> float:
    """``value`` as a float, where it is a finite number (not a bool) from ``lo`` to ``hi``."""
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
            or not math.isfinite(value) or not lo <= value <= hi):
        raise UsageError(f"PrepareOptions.{name}: {value!r} must be a number from {lo:g} to {hi:g}")
    return float(value)


def _choice(name: str, value: object, what: str, choices: list[str] | tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise UsageError(f"PrepareOptions.{name}: unknown {what} {value!r}; choose one of {', '.join(choices)}")
    return value


def source_paths(sources: object) -> list[str]:
    """``prepare``'s sources as a list of paths: one path (str or os.PathLike) is one source, else
    an iterable of them; ValueError (one line) for anything else or for none."""
    if isinstance(sources, (str, os.PathLike)):
        sources = [sources]
    if isinstance(sources, bytes) or not hasattr(sources, "__iter__"):
        raise UsageError(f"sources: {type(sources).__name__} is not a path (str or os.PathLike) or a list of paths")
    paths = []
    for s in sources:
        path = os.fspath(s) if isinstance(s, os.PathLike) else s
        if not isinstance(path, str):
            raise UsageError(f"sources: {s!r} is not a path (str or os.PathLike)")
        paths.append(path)
    if not paths:
        raise UsageError("sources: none given; name the corpus' archives and/or folders")
    return paths


def resolve_rates(opts: PrepareOptions, sources: list[str] = ()) -> PrepareOptions:
    """Fill in the corpus' frame rates (the one ``sources`` state, else the corpus'); DatasetError
    unless the source rate is an integer multiple of the output rate (every k-th frame is kept,
    starting with the first)."""
    corpus = get_corpus(opts.corpus)
    source = opts.source_fps or corpus.source_rate(list(sources)) or corpus.source_fps
    fps = opts.fps or (corpus.default_fps if source == corpus.source_fps else source)
    if fps <= 0 or source <= 0 or source % fps:
        raise DatasetError(f"--fps {fps} does not divide the source rate {source} fps: fxh keeps every k-th "
                           "frame and does not interpolate scans")
    return replace(opts, fps=fps, source_fps=source)

