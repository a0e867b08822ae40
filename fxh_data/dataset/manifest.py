"""The manifest: load it, check it against ``schemas/manifest.schema.json``, read its records."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re

from fxh_data.corpora import BIWI_EMOTIONS
from fxh_data.dataset.records import SampleRecord, ShardEntry
from fxh_data.errors import DatasetError, InputError
from fxh_data.io.archive import open_regular

MANIFEST = "manifest.json"


CHECKSUM_FIELD = "manifest_sha256"
# A manifest takes about 1 KB a sample (BIWI's 1,100 samples: 1.1 MB), so this is some 125,000 samples, a hundred
# times any published 4D face corpus; a bigger file is refused before it is parsed (parsing costs ~8 times its size).
MANIFEST_LIMIT = 128 << 20
# Levels of arrays and objects: a manifest of fxh-data prepare nests 6; the schema's open objects (tool,
# provenance) leave room, not for 33. Deeper is refused before parsing (json's recursion never meets it).
MAX_NESTING = 32
_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)  # a JSON string, escapes included
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def manifest_checksum(manifest: dict) -> str:
    """sha256 of the manifest's canonical JSON with its own checksum field blank: any change to
    the file's content, a flipped byte in free text included, changes it."""
    from fxh_data.io.atomic import dumps_json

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


def nesting(raw: bytes) -> int:
    """How deep ``raw``'s arrays and objects nest, found without parsing it: the most brackets
    open at once, outside strings. Up to where a JSON parser stops (at the end, or at its first
    error) it sees the same strings, so it never recurses deeper than this."""
    brackets = _STRING.sub(b"", raw).translate(None, _NOT_BRACKETS)
    return max(itertools.accumulate(1 if b in b"[{" else -1 for b in brackets), default=0)


def parse_manifest(raw: bytes, source: str) -> object:
    """``raw`` parsed as JSON, once it is no larger than ``MANIFEST_LIMIT`` bytes and nests no
    deeper than ``MAX_NESTING``; DatasetError (one line naming ``source``) otherwise, or when it
    is not UTF-8 JSON. Not checked against the schema."""
    if len(raw) > MANIFEST_LIMIT:
        raise DatasetError(f"{source}: more than {MANIFEST_LIMIT} bytes; not a manifest of fxh-data prepare")
    depth = nesting(raw)
    if depth > MAX_NESTING:
        raise DatasetError(f"{source}: nested {depth} levels deep (a manifest nests at most {MAX_NESTING}); not a "
                           "manifest of fxh-data prepare")
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{source}: not valid JSON ({exc})") from None


def read_manifest(path: str) -> object:
    """The manifest file at ``path``, parsed (``parse_manifest``): a regular file only (a fifo or
    device is refused unopened), never more than ``MANIFEST_LIMIT`` + 1 bytes read.
    FileNotFoundError when it is missing; DatasetError (one line) for any other fault."""
    try:
        with open_regular(path) as f:
            raw = f.read(MANIFEST_LIMIT + 1)
    except InputError as exc:
        raise DatasetError(str(exc)) from None
    return parse_manifest(raw, path)


def load_manifest(folder: str, check_schema: bool = True) -> dict:
    """Read ``folder/manifest.json`` (``read_manifest``); DatasetError (one line) when missing,
    too large, too deep, not JSON or off-schema."""
    path = os.path.join(folder, MANIFEST)
    try:
        manifest = read_manifest(path)
    except FileNotFoundError:
        raise DatasetError(f"{path}: no manifest; is {folder} a dataset made by fxh-data prepare?") from None
    if check_schema:
        errors = schema_errors(manifest)
        if errors:
            raise DatasetError(f"{path}: does not match the manifest schema: {errors[0]}")
    return manifest
