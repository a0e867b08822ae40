"""Per-subject normalisation recipes and their inverses (docs/facts.md §2).

All arithmetic is float64; the stored result is that value rounded once to float32.

- ``faceXhubert`` (default; FaceXHuBERT Algorithm 2 as its code does it): per axis a,
  ``v_a' = (v_a − mean_a(T)) / (max_a(T) − min_a(T))`` with T the subject's neutral template.
  Anisotropic.
- ``isotropic``: the same centre, one scale for all axes, the template's largest axis range;
  shape-preserving.
- ``codetalker`` (FaceFormer, CodeTalker, SelfTalk, …): rotate the declared axes to y up, front
  +z (``CorpusSpace.rotation``: π about x, y → −y, z → −z, for BIWI's camera frame and for a corpus
  that declares no axes, as CodeTalker does for BIWI; none for FLAME's y up, +z front), then
  centre each mesh on its own vertex mean and scale it to total surface area 1, with each frame's
  own statistics. Those per-frame statistics are stored with the sample; a prediction, which has
  none, is mapped back with the template's.
- ``none``: the raw units and axes as they are (mean 0, scale 1), as the VOCASET trainers use them
  (CodeTalker's ``vocaset/process_voca_data.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fxh_data.corpora import IDENTITY_ROTATION, PI_ABOUT_X
from fxh_data.errors import InputError, UsageError

RECIPES = ("faceXhubert", "isotropic", "codetalker", "none")
Rotation = tuple[tuple[int, int], ...]  # per target axis x, y, z: (the raw axis it is, its sign): CorpusSpace.rotation


def rotate(v: np.ndarray, rotation: Rotation) -> np.ndarray:
    """Raw (..., 3) → the rotated frame, float64 (a fresh array)."""
    axes, signs = zip(*rotation, strict=True)
    src = v if axes == (0, 1, 2) else np.asarray(v)[..., list(axes)]
    return np.multiply(src, np.array(signs, np.float64), dtype=np.float64)


def unrotate(v: np.ndarray, rotation: Rotation) -> np.ndarray:
    """``rotate``'s inverse: rotated (..., 3) float64 → raw axes."""
    out = np.empty_like(v)
    for target, (axis, sign) in enumerate(rotation):
        out[..., axis] = v[..., target] * sign
    return out


@dataclass
class SubjectStats:
    """Statistics from a subject's template: ``raw = normalised * scale + mean`` (after the
    rotation's inverse for codetalker). mean, scale: (3,) float64, raw units. ``rotation``: what
    codetalker rotates by (``CorpusSpace.rotation``; the identity for the other recipes)."""

    recipe: str
    mean: np.ndarray
    scale: np.ndarray
    rotation: Rotation = PI_ABOUT_X

    def __post_init__(self) -> None:
        if self.recipe != "codetalker":
            self.rotation = IDENTITY_ROTATION

    def to_json(self) -> dict:
        d = {"recipe": self.recipe, "mean": self.mean.tolist(), "scale": self.scale.tolist(),
             "rotate_pi_about_x": self.rotation == PI_ABOUT_X and self.recipe == "codetalker"}
        return {**d, "rotation": [list(r) for r in self.rotation]} if self.recipe == "codetalker" else d

    @classmethod
    def from_json(cls, d: dict) -> SubjectStats:
        """A manifest's record; one without ``rotation`` (written before it was recorded) rotated
        π about x where ``rotate_pi_about_x``."""
        rotation = d.get("rotation")
        if rotation is None:
            rotation = PI_ABOUT_X if d.get("rotate_pi_about_x") else IDENTITY_ROTATION
        rotation = tuple((int(a), int(s)) for a, s in rotation)
        if sorted(a for a, _ in rotation) != [0, 1, 2] or any(s not in (-1, 1) for _, s in rotation):
            raise UsageError(f"rotation {rotation} is no signed permutation of x, y, z")
        return cls(d["recipe"], np.asarray(d["mean"], np.float64), np.asarray(d["scale"], np.float64), rotation)


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Total triangle area of (..., V, 3) vertices: shape (...), float64."""
    v = np.asarray(vertices, np.float64)
    a, b, c = v[..., faces[:, 0], :], v[..., faces[:, 1], :], v[..., faces[:, 2], :]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=-1).sum(-1)


def subject_stats(template: np.ndarray, faces: np.ndarray | None, recipe: str, source: str,
                  rotation: Rotation = PI_ABOUT_X) -> SubjectStats:
    """Stats of a (V, 3) raw template; ``rotation``: codetalker's, from the subject's declared axes
    (``CorpusSpace.rotation``; π about x where none are declared). A degenerate template (zero
    range or area) is an InputError."""
    if recipe not in RECIPES:
        raise UsageError(f"unknown recipe {recipe!r}; choose one of {', '.join(RECIPES)}")
    t = np.asarray(template, np.float64)
    if recipe == "none":
        return SubjectStats(recipe, np.zeros(3), np.ones(3))
    if recipe == "codetalker":
        if faces is None or len(faces) == 0:
            raise InputError(source, "template has no faces; the codetalker recipe needs its surface area",
                             "degenerate_template")
        t = rotate(t, rotation)
        mean = t.mean(0)
        scale = np.full(3, np.sqrt(surface_area(t, faces)))
    else:
        mean = t.mean(0)
        ranges = np.ptp(t, axis=0)
        scale = ranges if recipe == "faceXhubert" else np.full(3, ranges.max())
    if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
        raise InputError(source, f"degenerate template (axis ranges {np.ptp(template, 0).tolist()})",
                         "degenerate_template")
    return SubjectStats(recipe, mean, scale, rotation)


def frame_stats(frames: np.ndarray, faces: np.ndarray, rotation: Rotation = PI_ABOUT_X) -> np.ndarray:
    """codetalker per-frame statistics of raw (T, V, 3) frames: (T, 4) float64 = mean xyz of the
    frame rotated by ``rotation`` (the subject's ``SubjectStats.rotation``), then sqrt of its surface area."""
    v = rotate(frames, rotation)
    return np.column_stack([v.mean(1), np.sqrt(surface_area(v, faces))])


def normalise(frames: np.ndarray, stats: SubjectStats, per_frame: np.ndarray | None = None) -> np.ndarray:
    """Raw (T, V, 3) or (V, 3) → normalised float32 of the same shape.

    For codetalker, ``per_frame`` is ``frame_stats(frames)`` (T, 4); without it the template's
    statistics are used (as for a template or a prediction).
    """
    # float64 throughout; the ufuncs write into one private buffer (same rounding as the
    # plain expression, fewer passes over memory).
    if stats.recipe == "codetalker":
        v = rotate(frames, stats.rotation)
        if per_frame is not None:
            v -= per_frame[:, None, :3]
            v /= per_frame[:, None, 3:4]
            return v.astype(np.float32)
        v -= stats.mean
    else:
        v = np.subtract(frames, stats.mean, dtype=np.float64)
    v /= stats.scale
    return v.astype(np.float32)


def denormalise(normalised: np.ndarray, stats: SubjectStats, per_frame: np.ndarray | None = None) -> np.ndarray:
    """Inverse of ``normalise``: normalised (T, V, 3) or (V, 3) → raw units, float64."""
    v = np.asarray(normalised, np.float64)
    if stats.recipe == "codetalker" and per_frame is not None:
        v = v * per_frame[:, None, 3:4] + per_frame[:, None, :3]
    else:
        v = v * stats.scale + stats.mean
    return unrotate(v, stats.rotation) if stats.recipe == "codetalker" else v
