"""User-facing errors: one line naming the file and the fault, never a traceback."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: ``source`` is the file (or archive member) at fault, ``reason`` a short code."""

    def __init__(self, source: str, message: str, reason: str = "unreadable") -> None:
        super().__init__(f"{source}: {message}")
        self.source = source
        self.message = message
        self.reason = reason


class DatasetError(Exception):
    """A prepared dataset (or an output folder) cannot be used as asked."""
