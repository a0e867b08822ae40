"""The dataset folder ``prepare`` writes into: the request (command) a dataset was made by, what
to do with an earlier run's content (``reconcile``), the names fxh owns there, and the records a
run leaves in its work folder (``WORK``) so that a rerun resumes.

The work folder ``DIR/.fxh-work`` holds ``tasks/`` (stage 1's ``StagedTask`` markers), ``raw/``,
``audio/`` and ``templates/`` (staged arrays) and ``shards/`` (stage 2's ``WrittenShard``
records); it is removed once the manifest is written.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from typing import TypeVar

from fxh_data.dataset.manifest import CHECKSUM_FIELD, MANIFEST, manifest_checksum, read_json
from fxh_data.dataset.shards import SHARD_NAME
from fxh_data.errors import DatasetError
from fxh_data.io.outdir import OutputFolder, inside
from fxh_data.prepare.manifest_build import FORMAT, TEMPLATES
from fxh_data.prepare.options import PrepareOptions
from fxh_data.prepare.stage import TaskPlan

WORK = ".fxh-work"
WORK_FOLDERS = ("tasks", "raw", "audio", "templates", "shards")
R = TypeVar("R")

_REQUEST_OPTIONS = ("corpus", "fps", "source_fps", "recipe", "vertex_dtype", "tolerance_s", "allow_misaligned",
                    "shard_bytes", "units", "up", "front")  # what the output depends on (not --jobs, --force, progress)


def request_for(sources: list[str], opts: PrepareOptions, task_plan: TaskPlan) -> dict:
    """The command a dataset was made by: its sources (as absolute paths, in sorted order: the
    output does not depend on their order), the options the output depends on, and a stamp of
    every input (path, size, mtime) so that a changed input is noticed."""
    return {"sources": sorted({os.path.abspath(s) for s in sources}),
            "options": {k: getattr(opts, k) for k in _REQUEST_OPTIONS},
            "inputs": {f"{t.labels[0]}{'#' + t.part if t.part else ''}": t.id for t in task_plan.tasks}}


def _differences(before: dict, now: dict) -> list[str]:
    """What differs between two requests, in words."""
    out = []
    if before["sources"] != now["sources"]:
        out.append(f"sources {' '.join(now['sources'])} instead of {' '.join(before['sources'])}")
    for k in _REQUEST_OPTIONS:
        if before["options"].get(k) != now["options"][k]:
            out.append(f"{k} {now['options'][k]!r} instead of {before['options'].get(k)!r}")
    if before.get("selection") != now.get("selection"):
        out.append("other --vertices/--regions files or contents (or none)")
    if not out and before["inputs"] != now["inputs"]:
        changed = sorted(set(before["inputs"].items()) ^ set(now["inputs"].items()))
        names = sorted({name for name, _ in changed})
        out.append(f"inputs changed since: {', '.join(names[:3])}{' …' if len(names) > 3 else ''}")
    return out


def reconcile(folder: OutputFolder, request: dict, force: bool) -> dict | None:
    """Decide what to do with the folder's previous content: returns the finished manifest when
    the same command made it (up to date); clears fxh's own files for a rebuild; raises
    DatasetError for another command's dataset or unfinished run without ``force``."""
    if folder.previous is None:
        return None
    out = folder.path
    finished = os.path.exists(os.path.join(out, MANIFEST))
    if not finished and not os.path.isdir(os.path.join(out, WORK)):
        return None  # claimed, but nothing was written yet
    previous = folder.previous.get("request")
    differences = ["made by an earlier fxh that kept no record of its command"] if previous is None \
        else _differences(previous, request)
    if finished and not differences and not force:
        shutil.rmtree(os.path.join(out, WORK), ignore_errors=True)  # a run killed after its manifest
        return read_json(os.path.join(out, MANIFEST))[0]
    if differences and not force:
        what = "a dataset made" if finished else "an unfinished run"
        raise DatasetError(f"{out}: holds {what} by another command ({'; '.join(differences)}); rerun that "
                           "command, use another -o, or add --force to rebuild it")
    if finished or differences:
        clear_dataset(out)
    return None


def is_own_name(name: str) -> bool:
    """The names fxh writes in a dataset folder (what it may replace or remove there)."""
    return name in (MANIFEST, TEMPLATES) or bool(SHARD_NAME.match(name))


def clear_dataset(out: str) -> None:
    """Remove fxh's own files from a dataset folder it owns (for --force or another command):
    the manifest first, so that a kill midway never leaves a complete-looking dataset."""
    for name in [MANIFEST] + sorted(os.listdir(out)):
        path = os.path.join(out, name)
        if is_own_name(name) and os.path.isfile(path):
            os.remove(path)
    shutil.rmtree(os.path.join(out, WORK), ignore_errors=True)


def is_legacy_dataset(folder: str) -> bool:
    """A dataset written before folders carried a marker: a manifest of fxh's format whose own
    checksum holds."""
    try:
        m, _ = read_json(os.path.join(folder, MANIFEST))
    except (FileNotFoundError, DatasetError):
        return False
    return isinstance(m, dict) and m.get("format") == FORMAT and m.get(CHECKSUM_FIELD) == manifest_checksum(m)


def check_disjoint(sources: list[str], out: str) -> None:
    """The output folder must not lie inside a source folder (its files would be read as input
    on the next run) nor hold a source (a rebuild would remove it)."""
    for src in sources:
        if os.path.isdir(src) and inside(out, src):
            raise DatasetError(f"-o {out} lies inside the source folder {src}; choose an output folder outside it")
        if inside(src, out):
            raise DatasetError(f"source {src} lies inside the output folder {out}; choose another -o")


def remove_stale_shards(out: str, keep: set[str]) -> None:
    """Shards of fxh's naming that the manifest does not list (left by an earlier plan)."""
    for name in os.listdir(out):
        if SHARD_NAME.match(name) and name not in keep:
            os.remove(os.path.join(out, name))


def read_record(path: str, parse: Callable[[object], R]) -> R | None:
    """A record a run left in the work folder; None where there is none or it cannot be read
    (written by another fxh version, or damaged): its work is then done again."""
    try:
        with open(path, "rb") as f:
            return parse(json.loads(f.read().decode("utf-8")))
    except FileNotFoundError:
        return None
    except (UnicodeDecodeError, json.JSONDecodeError, DatasetError):
        return None


def shard_record_path(work: str, name: str) -> str:
    """Where stage 2 keeps the ``WrittenShard`` record of shard ``name`` in the work folder."""
    return os.path.join(work, "shards", name + ".json")
