"""Crash points: the places where a power cut is most interesting, for the kill tests.

With ``FXH_CRASH_AT=<point>:<n>`` in the environment, the n-th time this process reaches
``crash_point(<point>)`` it acts: by default it kills its whole process group with SIGKILL (a
power cut: no handler, no cleanup, workers too); with ``<point>:<n>:stall`` it stops there for a
minute instead, so that a test can deliver a real signal at a known place. The points: ``task``
(a stage-1 marker written), ``shard`` (a shard and its record written), ``templates``,
``manifest`` (written, the work folder not yet removed); ``check`` (validate: a shard checked);
``export`` (a sequence exported); ``checkpoint`` (fxh-train: a checkpoint saved). Unset, a point
costs a dict lookup.
"""

from __future__ import annotations

import os
import signal
import time

_ENV = "FXH_CRASH_AT"
_STALL_S = 60.0
_counts: dict[str, int] = {}


def crash_point(name: str) -> None:
    spec = os.environ.get(_ENV)
    if not spec:
        return
    point, _, rest = spec.partition(":")
    if point != name:
        return
    n, _, action = rest.partition(":")
    _counts[name] = _counts.get(name, 0) + 1
    if _counts[name] != int(n or 1):
        return
    if action == "stall":
        time.sleep(_STALL_S)
    elif os.getpgrp() in (os.getpid(), os.getppid()):  # the group is this command's: kill it whole
        os.killpg(os.getpgrp(), signal.SIGKILL)
    else:  # started inside someone else's group (a test runner's): spare it
        os.kill(os.getpid(), signal.SIGKILL)
