"""fxh's own errors, all under ``FxhError``: what the user can fix (or the system refused), which
every command says in one line (``prog: error: MESSAGE``, exit status ``exit_status``), never with
a traceback. Anything else a command raises is a bug in fxh. Torch-free: the model's errors live
here too, so that a command catches them without importing torch (``fxh_model`` re-exports them)."""

from __future__ import annotations


class FxhError(Exception):
    """The root of fxh's errors: one line, exit status ``exit_status`` (2: the user can fix it)."""

    exit_status = 2


class InputError(FxhError):
    """Bad input: ``source`` is the file (or archive member) at fault, ``reason`` a short code."""

    def __init__(self, source: str, message: str, reason: str = "unreadable") -> None:
        super().__init__(f"{source}: {message}")
        self.source = source
        self.message = message
        self.reason = reason


class DatasetError(FxhError):
    """A prepared dataset (or an output folder) cannot be used as asked."""


class UsageError(FxhError, ValueError):
    """A request that cannot be done as asked: an option, an argument or a combination of them.
    A ValueError too, as these were before they had a class of their own."""


class DependencyError(FxhError, ImportError):
    """An optional dependency is installed but cannot be used (numba that does not import). An
    ImportError too, as it was before it had a class of its own."""


class CheckpointError(FxhError):
    """A checkpoint that cannot be used (one line)."""


class EncoderError(FxhError):
    """The encoder weights could not be loaded (one line, says how to provide them)."""


class TrainingDiverged(FxhError):
    """The loss or the weights stopped being finite (one line)."""


class ProcessLost(FxhError):
    """A process training relies on died (a DataLoader worker, another torchrun process): the
    system's doing, so exit status 1 (one line)."""

    exit_status = 1
