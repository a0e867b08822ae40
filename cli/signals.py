"""Signals end a command the way Ctrl-C does: an exception in the main thread, so that every
``finally`` and ``with`` runs (temporary files removed, worker processes stopped, locks released),
then one line and the conventional exit status 128 + signal number."""

from __future__ import annotations

import signal
import sys

HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(BaseException):
    """A handled signal arrived. A BaseException, as KeyboardInterrupt is: ``except Exception``
    in library code must not swallow it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


def _raise(signum: int, frame) -> None:
    for s in HANDLED:  # the first signal decides; more while cleaning up change nothing
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signum)


def raise_on_signals() -> None:
    """From now on SIGINT, SIGTERM and SIGHUP raise ``Interrupted`` in the main thread."""
    for s in HANDLED:
        signal.signal(s, _raise)


def report(prog: str, exc: Interrupted, hint: str) -> int:
    """Print the one line (``prog: interrupted (SIGTERM); hint``) and return the exit status."""
    print(f"{prog}: interrupted ({signal.Signals(exc.signum).name}){'; ' + hint if hint else ''}", file=sys.stderr)
    return exc.exit_status
