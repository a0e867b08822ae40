"""Output folders that fxh owns: recognised by a marker file, locked while they are written.

fxh writes into a folder only when it is new, empty, or marked as fxh's own of the same kind
(``.fxh-dataset``, ``.fxh-export``); any other non-empty folder is refused with one line and
left untouched, so nobody's ``shard-backup.tar`` or ``templates.npz`` is ever replaced. While a
command writes, it holds an exclusive ``flock`` on the folder itself (the marker is replaced by
rename, so it cannot carry the lock): a second command on the same folder is refused instead of
mixing its files with the first's. The lock goes with the process, however it ends.
"""

from __future__ import annotations

import json
import os
import re
import stat
from collections.abc import Callable

from fxh_data.errors import DatasetError
from fxh_data.io.archive import file_kind
from fxh_data.io.atomic import write_json

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; the ownership rules still hold
    fcntl = None

MARKER_FORMAT = "fxh-output"
# Temporary files are '.<final name>.<pid>.partial' (fxh_data.io.atomic); only those of fxh's own
# final names are cleared from a folder fxh owns.
_PARTIAL = re.compile(r"^\.(.+)\.\d+\.partial(?:\.[A-Za-z0-9]+)?$")


def marker_name(kind: str) -> str:
    return f".fxh-{kind}"


class OutputFolder:
    """Claim ``path`` for a command of ``kind`` ('dataset', 'export').

    ``legacy(path)`` recognises a folder of this kind written before markers existed. After
    ``claim()``, ``previous`` is the marker's record (None for a new or empty folder) and
    ``created`` says whether this command made the folder.
    """

    def __init__(self, path: str, kind: str, legacy: Callable[[str], bool] | None = None) -> None:
        self.path = path
        self.kind = kind
        self.legacy = legacy
        self.marker = os.path.join(path, marker_name(kind))
        self.previous: dict | None = None
        self.created = False
        self._fd: int | None = None

    def claim(self) -> OutputFolder:
        if os.path.lexists(self.path) and not os.path.isdir(self.path):
            raise DatasetError(f"{self.path}: exists and is not a folder; give a folder for -o")
        self.created = not os.path.lexists(self.path)
        os.makedirs(self.path, exist_ok=True)
        self._lock()
        try:
            self.previous = self._owned()
        except BaseException:
            self.release()
            raise
        return self

    def _lock(self) -> None:
        self._fd = os.open(self.path, os.O_RDONLY)
        if fcntl is None:
            return
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.release()
            raise DatasetError(f"{self.path}: another fxh command is writing into this folder right now; "
                               "wait for it to finish, or use another -o") from None

    def _owned(self) -> dict | None:
        """The marker's record; None for a new or empty folder; DatasetError for anyone else's."""
        names = os.listdir(self.path)
        if marker_name(self.kind) in names:
            try:
                with open(self.marker, "rb") as f:
                    record = json.load(f)
            except (OSError, ValueError) as exc:
                raise DatasetError(f"{self.marker}: unreadable fxh marker ({exc}); not touching {self.path}") from None
            if not isinstance(record, dict) or record.get("format") != MARKER_FORMAT or record.get("kind") != self.kind:
                raise DatasetError(f"{self.marker}: not an fxh {self.kind} marker; not touching {self.path}")
            return record
        others = [n for n in names if n.startswith(".fxh-") and n[5:] != self.kind and not n.startswith(".fxh-work")]
        if others:
            raise DatasetError(f"{self.path}: an fxh {others[0][5:]} folder, not a {self.kind} folder; "
                               "use another -o")
        if not names:
            return None
        if self.legacy is not None and self.legacy(self.path):
            return {"format": MARKER_FORMAT, "kind": self.kind, "request": None}
        raise DatasetError(f"{self.path}: not empty and not an fxh {self.kind} folder (no {marker_name(self.kind)} "
                           "marker); fxh writes only into a new or empty folder or one of its own: use another -o")

    def write_marker(self, request: dict | None) -> None:
        from fxh_data import __version__

        write_json(self.marker, {"format": MARKER_FORMAT, "kind": self.kind, "tool": f"fxh {__version__}",
                                 "request": request})

    def clear_partials(self, finals: Callable[[str], bool]) -> None:
        """Remove temporary files that fxh left for final names ``finals(name)`` accepts (a run
        killed mid-write): safe, since this process holds the folder's lock."""
        for name in os.listdir(self.path):
            m = _PARTIAL.match(name)
            if m and finals(m[1]):
                os.remove(os.path.join(self.path, name))

    def remove_if_created(self) -> None:
        """After a failed run on a folder this command made: leave no stray folder behind."""
        if self.created:
            for name in os.listdir(self.path):
                if name == marker_name(self.kind):
                    os.remove(self.marker)
            try:
                os.rmdir(self.path)
            except OSError:  # not empty: something of this run's must stay (resumable work)
                pass

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> OutputFolder:
        return self.claim()

    def __exit__(self, *exc) -> None:
        self.release()


def inside(path: str, folder: str) -> bool:
    """Whether ``path`` is ``folder`` or lies below it (links resolved)."""
    target, root = os.path.realpath(path), os.path.realpath(folder)
    return target == root or target.startswith(root.rstrip(os.sep) + os.sep)


def check_new_file(path: str, force: bool, inputs: tuple[str, ...] = (), option: str = "-o") -> None:
    """An output file may replace nothing that fxh cannot tell it wrote: refuse a folder, anything
    but a regular file (a symlink, a device, a pipe: a rename would replace it, even with
    ``force``), any of ``inputs`` or anything inside an input that is a folder (a dataset, a run: a
    command's output never overwrites what it reads, even with ``force``), and, unless ``force``,
    any existing file. ``option``: the option that names ``path``, for the messages."""
    if os.path.isdir(path):
        raise DatasetError(f"{path}: is a folder; {option} names the file to write")
    check_parent(path, option)
    for source in inputs:  # first: a link to an input is named as what it is, an input
        if not source or not os.path.exists(source):
            continue
        if os.path.isdir(source) and inside(path, source):
            raise DatasetError(f"{path}: lies inside {source}, an input of this command; choose a {option} outside it")
        if os.path.exists(path) and os.path.samefile(source, path):
            raise DatasetError(f"{path}: is an input of this command ({source}); choose another {option}")
    if os.path.lexists(path) and not stat.S_ISREG(os.lstat(path).st_mode):
        raise DatasetError(f"{path}: is not a regular file (a symlink, device or pipe); fxh replaces only regular "
                           f"files: choose another {option}")
    if os.path.lexists(path) and not force:
        raise DatasetError(f"{path}: exists; fxh does not overwrite files unless --force")


def check_parent(path: str, option: str = "-o") -> None:
    """The folder ``path`` is written in may be missing (the writers make it: ``atomic.replacing``),
    but the nearest part of it that exists must be a folder fxh may write in: a regular file, a
    fifo, a device or a broken link where a folder should be is refused before any work, in one
    line."""
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.lexists(parent):
        parent = os.path.dirname(parent)
    kind = file_kind(parent)
    if kind == "folder" and not os.access(parent, os.W_OK | os.X_OK):
        raise DatasetError(f"{path}: cannot write in {parent} (permission denied); choose another {option}")
    if kind != "folder":
        raise DatasetError(f"{path}: {parent} is {'a file' if kind is None else 'a ' + kind}, not a folder; "
                           f"choose another {option}")
