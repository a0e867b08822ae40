"""Vertex subsets and region lists for any topology (``prepare --vertices FILE --regions DIR``).

An index file is a JSON list of vertex indices (0-based ints) or of booleans (a mask, one per
vertex of the mesh), or a text file of indices separated by white space and/or commas (the
format of CodeTalker's and fxh's region lists, ``", "``-separated) or of 0s and 1s (a mask: a
text of 0s and 1s is read as a mask where it can be no index list, that is where a value
repeats). A subset keeps its vertices in the mesh's order: the file's indices are sorted, so a
subset is the mesh with vertices dropped. Duplicate, negative or out-of-range indices, an empty
list and a mask of the wrong length are refused, in one line naming the file.

Region lists (``lve.txt``: lip vertices; ``fdd.txt``: upper-face vertices; the names of the BIWI
lists, ``fxh_data/assets/biwi_regions``) index the full mesh (``full``, default: mapped into
the subset; a region vertex outside the subset is refused) or the kept vertices (``subset``:
positions in the subset, in mesh order).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass

import numpy as np

from fxh_data.errors import InputError

MAX_INDEX_FILE_BYTES = 64 << 20  # an index file larger than this is no vertex list of a face
MAX_INDEX_DIGITS = 18  # an index with more digits is beyond any mesh (and beyond int64)
INDEX, MASK = "indices", "mask"  # the two forms of an index file
REGION_NAMES = ("lve", "fdd")  # lip vertices (LVE), upper-face vertices (FDD): files <name>.txt
FULL, SUBSET = "full", "subset"  # what the region lists index: the whole mesh, or the kept vertices
REGION_INDEXING = (FULL, SUBSET)
REGION_ARRAY = "regions.{}"  # a region's indices (into the dataset's vertices) in templates.npz
SUBSET_REASON, REGIONS_REASON = "vertex_subset", "regions"  # the reasons a template is refused for
_TOKEN = re.compile(r"[0-9]+")


@dataclass(frozen=True)
class IndexFile:
    """An index file as read: its ``path`` as given, the ``sha256`` of its bytes, its ``form``
    (``INDEX`` or ``MASK``) and ``values``: the sorted indices (int64), or the mask (bool)."""

    path: str
    sha256: str
    form: str
    values: np.ndarray

    def indices(self, n_vertices: int, what: str) -> np.ndarray:
        """The sorted vertex indices (int64) it selects of a mesh of ``n_vertices`` (``what``
        names the mesh); InputError (one line, naming the file) where they do not fit it."""
        if self.form == MASK:
            if len(self.values) != n_vertices:
                raise InputError(self.path, f"a mask of {len(self.values)} vertices, but {what} has {n_vertices}",
                                 SUBSET_REASON)
            return np.flatnonzero(self.values).astype(np.int64)
        if int(self.values[-1]) >= n_vertices:
            raise InputError(self.path, f"vertex index {int(self.values[-1])} is beyond the {n_vertices} vertices "
                             f"(0 to {n_vertices - 1}) of {what}", SUBSET_REASON)
        return self.values


def read_index_file(path: str, masks: bool = True) -> IndexFile:
    """Read an index file (module docstring); ``masks``: a mask is accepted. InputError, one line
    naming the file, for anything but a list of distinct non-negative indices (or a mask that keeps
    a vertex)."""
    from fxh_data.dataset.manifest import nesting
    from fxh_data.io.archive import open_regular

    try:
        with open_regular(path) as f:  # a fifo or device is refused, not opened
            raw = f.read(MAX_INDEX_FILE_BYTES + 1)
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror or exc})") from None
    if len(raw) > MAX_INDEX_FILE_BYTES:
        raise InputError(path, f"larger than {MAX_INDEX_FILE_BYTES >> 20} MiB: no vertex index list")
    sha = hashlib.sha256(raw).hexdigest()
    expected = "a JSON list of vertex indices" + (" or of true/false (a mask)" if masks else "")
    if path.lower().endswith(".json"):
        if nesting(raw) > 1:
            raise InputError(path, f"nested JSON; expected {expected}")
        try:
            items = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:  # ValueError: bad JSON, or an integer too long to read
            raise InputError(path, f"not JSON ({exc}); expected {expected}") from None
        if not isinstance(items, list):
            raise InputError(path, f"a JSON {type(items).__name__}; expected {expected}")
        if masks and items and all(isinstance(v, bool) for v in items):
            return _mask(path, sha, np.array(items, dtype=bool))
        bad = next((v for v in items if isinstance(v, bool) or not isinstance(v, int)), None)
        if bad is not None:
            raise InputError(path, f"{json.dumps(bad)[:40]} is no vertex index; expected {expected}")
        return _indices(path, sha, items)
    try:
        tokens = raw.decode("ascii").replace(",", " ").split()
    except UnicodeDecodeError:
        raise InputError(path, "not ASCII text; expected 0-based vertex indices separated by commas or "
                               "spaces") from None
    bad = next((t for t in tokens if not _TOKEN.fullmatch(t)), None)
    if bad is not None:
        raise InputError(path, f"{bad[:40]!r} is no vertex index; expected 0-based vertex indices separated by "
                               "commas or spaces" + (", or a mask of 0s and 1s" if masks else ""))
    if masks and tokens and set(tokens) <= {"0", "1"} and len(set(tokens)) < len(tokens):
        return _mask(path, sha, np.array([t == "1" for t in tokens], dtype=bool))
    return _indices(path, sha, tokens)


def _mask(path: str, sha: str, mask: np.ndarray) -> IndexFile:
    if not mask.any():
        raise InputError(path, f"a mask of {len(mask)} vertices that keeps none")
    return IndexFile(path, sha, MASK, mask)


def _indices(path: str, sha: str, items: list) -> IndexFile:
    """Sorted distinct indices from ints or digit strings (their sizes bounded first)."""
    if not items:
        raise InputError(path, "no vertex index in it")
    if isinstance(items[0], str):
        long = next((t for t in items if len(t) > MAX_INDEX_DIGITS), None)
        if long is not None:
            raise InputError(path, f"vertex index {long[:24]}… is beyond any mesh")
        items = [int(t) for t in items]
    if any(v < 0 for v in items):
        raise InputError(path, f"negative vertex index {min(items)}")
    if max(items) >= 10**MAX_INDEX_DIGITS:
        raise InputError(path, f"vertex index {max(items)} is beyond any mesh")
    values = np.array(items, dtype=np.int64)
    ordered = np.sort(values)
    repeated = ordered[1:][ordered[1:] == ordered[:-1]]
    if len(repeated):
        raise InputError(path, f"vertex index {int(repeated[0])} is listed twice")
    return IndexFile(path, sha, INDEX, ordered)


def subset_faces(faces: np.ndarray | None, keep: np.ndarray, n_vertices: int) -> np.ndarray | None:
    """The (F', 3) faces (their dtype) whose three vertices are all in ``keep`` (sorted indices
    into a mesh of ``n_vertices``), re-indexed into the subset, in the faces' order; None stays None."""
    if faces is None:
        return None
    position = np.full(n_vertices, -1, np.int64)
    position[keep] = np.arange(len(keep))
    mapped = position[faces]
    return mapped[(mapped >= 0).all(axis=1)].astype(faces.dtype)


@dataclass(frozen=True)
class VertexSelection:
    """What ``prepare`` keeps of each mesh (``subset``: None keeps all) and the lip and upper-face
    lists it records (``regions``: name → file, None for none) with what they index."""

    subset: IndexFile | None = None
    regions: dict[str, IndexFile] | None = None
    regions_folder: str | None = None
    indexing: str = FULL

    def kept(self, n_vertices: int, what: str) -> np.ndarray | None:
        """The sorted indices kept of a mesh of ``n_vertices`` (None: all); InputError where the
        subset does not fit it."""
        return None if self.subset is None else self.subset.indices(n_vertices, what)

    def region_indices(self, n_vertices: int, what: str) -> dict[str, np.ndarray] | None:
        """Each region's sorted indices into the dataset's (kept) vertices of a mesh of
        ``n_vertices``; InputError (naming the region file) where one does not fit."""
        if self.regions is None:
            return None
        keep = self.kept(n_vertices, what)
        n_kept = n_vertices if keep is None else len(keep)
        out = {}
        for name, f in self.regions.items():
            if self.indexing == SUBSET or keep is None:
                if int(f.values[-1]) >= n_kept:
                    scope = "the subset" if keep is not None else what
                    raise InputError(f.path, f"vertex index {int(f.values[-1])} is beyond the {n_kept} vertices "
                                     f"(0 to {n_kept - 1}) of {scope}", REGIONS_REASON)
                out[name] = f.values
                continue
            if int(f.values[-1]) >= n_vertices:
                raise InputError(f.path, f"vertex index {int(f.values[-1])} is beyond the {n_vertices} vertices "
                                 f"(0 to {n_vertices - 1}) of {what}", REGIONS_REASON)
            at = np.searchsorted(keep, f.values)
            outside = f.values[(at >= len(keep)) | (keep[np.minimum(at, len(keep) - 1)] != f.values)]
            if len(outside):
                raise InputError(f.path, f"{len(outside)} of its {len(f.values)} vertices are not in the --vertices "
                                 f"subset {self.subset.path} (first: {int(outside[0])}); give a subset that "
                                 f"holds them, or lists in subset indexing (--regions-indexing {SUBSET})",
                                 REGIONS_REASON)
            out[name] = at.astype(np.int64)
        return out

    def digest(self) -> dict:
        """What the output depends on: the files' sha256 and the indexing (empty: no selection)."""
        out: dict = {}
        if self.subset is not None:
            out["vertices"] = self.subset.sha256
        if self.regions is not None:
            out["regions"] = {name: f.sha256 for name, f in self.regions.items()}
            out["regions_indexing"] = self.indexing
        return out


def read_selection(vertices: str | None, regions: str | None, indexing: str = FULL) -> VertexSelection:
    """The subset file ``vertices`` and the region lists in the folder ``regions`` (``lve.txt``,
    ``fdd.txt``), read and checked; InputError (one line naming the file) for a bad one."""
    subset = None if vertices is None else read_index_file(vertices)
    files = None
    if regions is not None:
        if not os.path.isdir(regions):
            raise InputError(regions, "not a folder of region lists (" + ", ".join(f"{n}.txt" for n in REGION_NAMES)
                             + ")")
        files = {}
        for name in REGION_NAMES:
            path = os.path.join(regions, f"{name}.txt")
            if not os.path.lexists(path):
                raise InputError(path, f"missing: --regions needs {' and '.join(f'{n}.txt' for n in REGION_NAMES)} "
                                 "(lip and upper-face vertex indices)")
            files[name] = read_index_file(path, masks=False)
    return VertexSelection(subset, files, regions, indexing)
