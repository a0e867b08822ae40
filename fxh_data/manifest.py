"""The manifest: load it, check it against ``schemas/manifest.schema.json``, read its records."""

from __future__ import annotations

import hashlib
import json
import os

from .corpora import BIWI_EMOTIONS
from .errors import DatasetError, InputError
from .io.archive import open_regular
from .records import SampleRecord, ShardEntry

MANIFEST = "manifest.json"


CHECKSUM_FIELD = "manifest_sha256"


def manifest_checksum(manifest: dict) -> str:
    """sha256 of the manifest's canonical JSON with its own checksum field blank: any change to
    the file's content, a flipped byte in free text included, changes it."""
    from .io.atomic import dumps_json

    return hashlib.sha256(dumps_json({**manifest, CHECKSUM_FIELD: ""})).hexdigest()


def seal(manifest: dict) -> dict:
    """The manifest with its checksum filled in."""
    return {**manifest, CHECKSUM_FIELD: manifest_checksum(manifest)}


def emotion_labels(manifest: dict) -> list[str]:
    """The dataset's emotion vocabulary: a sample's ``emotion`` indexes it. Datasets of schema 1
    and 2 (BIWI-shaped identity) have FaceXHuBERT's two labels."""
    return list(manifest["emotions"]) if manifest["schema_version"] >= 3 else list(BIWI_EMOTIONS)


def emotion_intensities(manifest: dict) -> list[int]:
    """The emotion intensities the dataset's samples carry, sorted (none before schema 3)."""
    return list(manifest["intensities"]) if manifest["schema_version"] >= 3 else []


def manifest_samples(manifest: dict) -> list[SampleRecord]:
    """The manifest's sample records, in order; DatasetError (one line naming the sample and the
    field) for one that is missing a field or holds a mistyped one."""
    return [SampleRecord.from_json(s, f"samples[{i}]") for i, s in enumerate(_array(manifest, "samples"))]


def manifest_shards(manifest: dict) -> list[ShardEntry]:
    """The manifest's shard entries, in order; DatasetError as for ``manifest_samples``."""
    return [ShardEntry.from_json(s, f"shards[{i}]") for i, s in enumerate(_array(manifest, "shards"))]


def _array(manifest: dict, name: str) -> list:
    items = manifest.get(name)
    if not isinstance(items, list):
        raise DatasetError(f"{name}: missing or not an array")
    return items


def schema_errors(manifest: object) -> list[str]:
    """Every JSON Schema violation, as 'path: message' lines (empty when valid)."""
    import jsonschema

    from fxh_schemas import load

    validator = jsonschema.Draft202012Validator(load("manifest"))
    out = []
    for err in sorted(validator.iter_errors(manifest), key=lambda e: list(map(str, e.absolute_path))):
        path = "/".join(str(p) for p in err.absolute_path) or "(top)"
        out.append(f"{path}: {err.message[:200]}")
    return out


def load_manifest(folder: str, check_schema: bool = True) -> dict:
    """Read ``folder/manifest.json``; DatasetError (one line) when missing, not JSON or off-schema."""
    path = os.path.join(folder, MANIFEST)
    try:
        with open_regular(path) as f:
            manifest = json.loads(f.read().decode("utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: no manifest; is {folder} a dataset made by fxh-data prepare?") from None
    except InputError as exc:  # a fifo or device is never opened for reading
        raise DatasetError(f"{path}: {exc.message}; a manifest is a file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from None
    if check_schema:
        errors = schema_errors(manifest)
        if errors:
            raise DatasetError(f"{path}: does not match the manifest schema: {errors[0]}")
    return manifest
