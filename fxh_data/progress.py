"""Progress bars with ETA (tqdm, on stderr) that worker processes can advance.

On a terminal the bar is live, redrawn in place. When stderr is not a terminal (a log file, a
pipe, CI) each redraw is a line of its own, at most one every ``LOG_INTERVAL_S`` seconds plus the
first and the last, with no carriage-return frames.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys

from tqdm import tqdm

_queue = None  # set in worker processes by the pool initializer
LIVE_INTERVAL_S = 0.1  # seconds between redraws of a bar on a terminal
LOG_INTERVAL_S = 10.0  # seconds between progress lines in a log
MAX_JOBS = 256  # worker processes: more is no machine's core count


def _init_worker(queue, parent: int) -> None:
    global _queue
    _queue = queue
    # Ctrl-C reaches the whole process group: the parent alone decides and stops the workers
    # (no worker tracebacks). SIGTERM kills a worker outright; its temporary files are
    # cleared by the next run.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)
    _die_with_parent(parent)


def _die_with_parent(parent: int) -> None:
    """On Linux, have the kernel kill this worker when its parent dies, however it dies (even
    by SIGKILL): no orphaned workers. A parent that died before this ran is noticed too."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


def worker_update(n: int) -> None:
    """Advance the parent's bar from a worker process."""
    if _queue is not None:
        _queue.put(n)


class _LogLines:
    """stderr for a bar in a log: each of tqdm's redraws (``\\r`` + the bar, padded with spaces to
    cover the last) becomes one line; its clearing writes (``\\r``, ``\\n``, nothing) and repeats vanish."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.last = ""

    def write(self, text: str) -> None:
        line = text.strip("\r\n ")
        if line and line != self.last:  # a bar closed with nothing new since its last line says it once
            self.stream.write(line + "\n")
            self.last = line

    def flush(self) -> None:
        self.stream.flush()


def bar(**kwargs) -> tqdm:
    """A tqdm bar on stderr: live on a terminal, a line every ``LOG_INTERVAL_S`` in a log."""
    if sys.stderr.isatty():
        return tqdm(dynamic_ncols=True, leave=True, mininterval=LIVE_INTERVAL_S, **kwargs)
    return tqdm(file=_LogLines(sys.stderr), ascii=True, leave=True, mininterval=LOG_INTERVAL_S, **kwargs)


class Progress:
    def __init__(self, desc: str, total: int, unit: str, enabled: bool, jobs: int = 1) -> None:
        self.bar = bar(total=total, desc=desc, unit=unit, unit_scale=unit == "B",
                       unit_divisor=1024 if unit == "B" else 1000, disable=not enabled)
        self.queue = mp.SimpleQueue() if jobs > 1 else None

    def pool_kwargs(self) -> dict:
        return {"initializer": _init_worker, "initargs": (self.queue, os.getpid())}

    def update(self, n: int) -> None:
        self.bar.update(n)

    def poll(self) -> None:
        while self.queue is not None and not self.queue.empty():
            self.bar.update(self.queue.get())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.poll()
        self.bar.close()


def run_jobs(bar: Progress, jobs: int, fn, calls: dict) -> dict:
    """Run ``fn(*args, progress=…)`` for each ``key: args`` in ``calls``, in this process
    (jobs ≤ 1) or on a process pool, advancing ``bar``; returns ``{key: result}``."""
    if jobs <= 1:
        return {key: fn(*args, progress=bar.update) for key, args in calls.items()}
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    results = {}
    pool = ProcessPoolExecutor(jobs, **bar.pool_kwargs())
    try:
        pending = {pool.submit(fn, *args, progress=worker_update): key for key, args in calls.items()}
        while pending:
            done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            bar.poll()
            for fut in done:
                results[pending.pop(fut)] = fut.result()
    except BaseException:  # an error, Ctrl-C or SIGTERM: stop the workers now, not after their tasks
        _terminate(pool)
        raise
    pool.shutdown()
    bar.poll()
    return results


def _terminate(pool) -> None:
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14
    if terminate is not None:
        terminate()
        return
    for proc in list((pool._processes or {}).values()):
        proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)
