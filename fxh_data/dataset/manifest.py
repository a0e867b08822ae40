"""The manifest: load it, check it against ``schemas/manifest.schema.json`` and read it into a
``Manifest`` record, once (``load_manifest``; ``parse_manifest`` for bytes already fetched)."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import re
import stat

from fxh_data.dataset.records import Manifest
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


def parse_json(raw: bytes, source: str) -> object:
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


def read_json(path: str) -> tuple[object, FileId]:
    """The manifest file at ``path`` parsed (``parse_json``), and the identity of the file read: a
    regular file only (a fifo or device is refused unopened), never more than ``MANIFEST_LIMIT``
    + 1 bytes read. FileNotFoundError when it is missing; DatasetError (one line) for any other
    fault."""
    try:
        with open_regular(path) as f:
            opened = file_id(os.fstat(f.fileno()))
            raw = f.read(MANIFEST_LIMIT + 1)
    except InputError as exc:
        raise DatasetError(str(exc)) from None
    return parse_json(raw, path), opened


def manifest_record(doc: object, source: str, check_schema: bool = True) -> Manifest:
    """The parsed manifest ``doc`` as a ``Manifest``: checked against the schema (unless
    ``check_schema=False``), then read into its records; DatasetError (one line naming ``source``
    and the first fault) otherwise."""
    if check_schema:
        errors = schema_errors(doc)
        if errors:
            raise DatasetError(f"{source}: does not match the manifest schema: {errors[0]}")
    try:
        return Manifest.from_json(doc, "")
    except DatasetError as exc:
        raise DatasetError(f"{source}: {exc}") from None


def parse_manifest(raw: bytes, source: str, check_schema: bool = True) -> Manifest:
    """The manifest ``raw`` (``parse_json``, then ``manifest_record``)."""
    return manifest_record(parse_json(raw, source), source, check_schema)


def load_manifest(folder: str, check_schema: bool = True) -> Manifest:
    """``folder/manifest.json`` read (``read_json``) into a ``Manifest`` (``manifest_record``) that
    knows its ``folder`` and the ``file_id`` of the file read; DatasetError (one line) when
    missing, too large, too deep, not JSON, off-schema or off its records."""
    path = os.path.join(folder, MANIFEST)
    try:
        doc, opened = read_json(path)
    except FileNotFoundError:
        raise DatasetError(f"{path}: no manifest; is {folder} a dataset made by fxh-data prepare?") from None
    return dataclasses.replace(manifest_record(doc, path, check_schema), folder=folder, file_id=opened)


# What a file of the dataset was when it was read: (st_dev, st_ino, st_size, st_mtime_ns); None where it was
# missing or no regular file.
FileId = tuple[int, int, int, int]


def file_id(st: os.stat_result) -> FileId | None:
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns) if stat.S_ISREG(st.st_mode) else None
