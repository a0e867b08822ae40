"""How every command reports a failure: one line, ``prog: error: …``, and its exit status (2 for
what the user can fix, 1 for what the system refused); never a traceback for bad input."""

from __future__ import annotations

import sys

# the model's own errors, by module: those modules import torch, so they are looked up only once loaded
_MODEL_ERRORS = {"fxh_model.checkpoint": ("CheckpointError",), "fxh_model.network.encoder": ("EncoderError",),
                 "fxh_model.training.trainer": ("TrainingDiverged", "ProcessLost")}


def os_error_line(exc: OSError) -> str:
    """The system's word on a failed read or write, with what to do where the disk is full."""
    import errno

    where = exc.filename or "writing"
    hint = ""
    if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        hint = "; no file under a final name is partial: free space and rerun the same command to resume"
    return f"{where}: {exc.strerror or exc}{hint}"


def fail(prog: str, exc: Exception) -> int:
    """Print ``exc`` as one line; exit status 1 for an OSError or an error that says so (its
    ``exit_status``: a process the system killed), 2 for anything else."""
    from fxh_data.io.names import safe_text

    print(f"{prog}: error: {safe_text(os_error_line(exc) if isinstance(exc, OSError) else str(exc))}", file=sys.stderr)
    return 1 if isinstance(exc, OSError) else getattr(exc, "exit_status", 2)


def missing(prog: str, exc: ModuleNotFoundError, prefer: str) -> int:
    """One line naming the extra that brings a missing optional module (``prefer``: the command's
    own extra, where several bring it); anything else goes on."""
    from fxh_data.extras import missing_extra

    line = missing_extra(exc, prefer=prefer)
    if line is None:
        raise exc
    print(f"{prog}: error: {line}", file=sys.stderr)
    return 2  # as for numba that cannot be imported (fail)


def data_errors() -> tuple[type[BaseException], ...]:
    """The exceptions fxh-data's commands say in one line."""
    from fxh_data.errors import DatasetError, InputError

    return InputError, DatasetError, ValueError, OSError


def user_errors() -> tuple[type[BaseException], ...]:
    """The exceptions the model commands say in one line. A model module that was never imported
    raised nothing: without torch (fxh-eval --predictions needs none) its errors are not looked up."""
    model = tuple(getattr(sys.modules[name], error) for name, errors in _MODEL_ERRORS.items() if name in sys.modules
                  for error in errors)
    return (*data_errors(), *model, KeyError)
