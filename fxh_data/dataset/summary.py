"""``inspect``: counts, durations and frames per subject and split, and what was skipped."""

from __future__ import annotations

from fxh_data.dataset.records import Manifest, SampleRecord
from fxh_data.motion.channels import KNOWN_SETS, order_difference


def _tally(samples: list[SampleRecord], fps: int) -> dict:
    frames = sum(s.frames for s in samples)
    return {"samples": len(samples), "frames": frames, "seconds": round(frames / fps, 2)}


def channel_order(manifest: Manifest) -> list[dict] | None:
    """Where a dataset's channels stand apart from their known set's canonical order (``name``,
    ``position`` in the dataset, ``canonical`` position, 0-based); [] in that order; None for
    vertices and for channels of no known order (a custom set)."""
    r = manifest.motion
    known = KNOWN_SETS.get(r.channel_set or "")
    if r.is_vertices or known is None:
        return None
    return [{"name": n, "position": i, "canonical": c} for n, i, c in order_difference(r.channels, known)]


def summarise(manifest: Manifest) -> dict:
    """What ``fxh-data inspect`` prints (its ``--json`` object)."""
    samples, fps = list(manifest.samples), manifest.fps
    by_key = {s.key: s for s in samples}
    subjects = {}
    for subject in manifest.subjects:
        subjects[subject] = _tally([s for s in samples if s.subject == subject], fps)
    splits = {preset: {name: _tally([by_key[k] for k in keys], fps) for name, keys in parts.items()}
              for preset, parts in manifest.splits.items()}
    emotions = {label: sum(s.emotion == i for s in samples) for i, label in enumerate(manifest.emotion_labels)}
    by_intensity = {str(n): sum(s.intensity == n for s in samples) for n in manifest.emotion_intensities}
    reasons: dict[str, int] = {}
    for sk in manifest.skipped:
        reasons[sk.reason] = reasons.get(sk.reason, 0) + 1
    return {
        "synthetic": manifest.synthetic,
        "corpus": manifest.corpus,
        "recipe": manifest.normalisation.recipe,
        "vertex_encoding": manifest.vertex_encoding,
        "vertices": manifest.vertices,
        "motion": manifest.motion.describe(),
        "representation": manifest.motion.to_json(),
        "channel_order": channel_order(manifest),  # out of the known set's canonical order (None: no such order)
        "fps": fps,
        "total": {**_tally(samples, fps), "shards": len(manifest.shards),
                  "bytes": sum(sh.size for sh in manifest.shards)},
        "counts": manifest.counts.to_json(),
        "subjects": subjects,
        "emotions": emotions,  # label → samples, in the vocabulary's order
        "intensities": by_intensity,  # intensity → samples (none before schema 3)
        "splits": splits,
        "default_split": manifest.default_split,
        "skipped_by_reason": reasons,
        "skipped": [{"key": sk.key, "reason": sk.reason, "message": sk.message, "source": sk.source}
                    for sk in manifest.skipped],
        "rejected": len(manifest.rejected),
    }
