"""How every command ends: ``run_command`` runs a command's body and says each failure the one way
fxh says it. fxh's own errors (``FxhError``) and the system's refusals (``OSError``) are one line,
``prog: error: …``, exit status 2 for what the user can fix and 1 for what the system refused
(``exit_status``); a signal is one line and 128 + its number; anything else is a bug in fxh: its
traceback, a line asking to report it, and ``EX_SOFTWARE``."""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable

from fxh_cli.signals import Interrupted, raise_on_signals, report
from fxh_data.errors import FxhError

EX_SOFTWARE = 70  # sysexits.h's "internal software error": a bug in fxh, never the user's 2 or the system's 1
BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a reader that went away
MISSING_EXTRA = 2  # an optional dependency that is not installed: the user can install it


def os_error_line(exc: OSError) -> str:
    """The system's word on a failed read or write, with what to do where the disk is full."""
    import errno

    where = exc.filename or "writing"
    hint = ""
    if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        hint = "; no file under a final name is partial: free space and rerun the same command to resume"
    return f"{where}: {exc.strerror or exc}{hint}"


def fail(prog: str, exc: FxhError | OSError) -> int:
    """Print ``exc`` as one line; exit status 1 for an OSError, else the error's ``exit_status``
    (2; 1 for a process the system killed)."""
    from fxh_data.io.names import safe_text

    print(f"{prog}: error: {safe_text(os_error_line(exc) if isinstance(exc, OSError) else str(exc))}", file=sys.stderr)
    return 1 if isinstance(exc, OSError) else exc.exit_status


def bug(prog: str) -> int:
    """An exception that is none of fxh's errors: its traceback, then where to report it."""
    traceback.print_exc()
    print(f"{prog}: internal error: this is a bug in fxh; please report it, with the traceback above and the command "
          "that gave it", file=sys.stderr)
    return EX_SOFTWARE


def run_command(prog: str, body: Callable[[], int], prefer: str, resume_hint: Callable[[], str] = str) -> int:
    """``body()``'s exit status, or the failure's: signals raise from here on (cli.signals); a
    missing optional module names the extra that brings it (``prefer``: the command's own extra,
    where several bring it); ``resume_hint()`` is said after an interruption."""
    from fxh_data.extras import missing_extra

    raise_on_signals()
    try:
        return body()
    except ModuleNotFoundError as exc:
        line = missing_extra(exc, prefer=prefer)
        if line is None:  # no extra brings it: fxh's own import is broken
            return bug(prog)
        print(f"{prog}: error: {line}", file=sys.stderr)
        return MISSING_EXTRA
    except BrokenPipeError:  # the reader went away (`| head`): not an error worth a message
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return BROKEN_PIPE
    except (FxhError, OSError) as exc:  # bad input, one line (exit 2); disk full, permissions: the system's word (1)
        return fail(prog, exc)
    except Interrupted as exc:
        return report(prog, exc, resume_hint())
    except Exception:
        return bug(prog)
