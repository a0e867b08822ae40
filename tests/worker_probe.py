"""What a DataLoader worker of tests/test_workers.py runs, in a module of its own so that a spawned
worker imports only what any worker over fxh's dataset imports (torch, fxh_data), not pytest."""

import os

import psutil
import torch  # noqa: F401  (a worker has it; a fresh process measured for comparison must too)

import fxh_data.dataset.torch_dataset  # noqa: F401


def with_rss(item: dict) -> dict:
    """A DataLoader's collate_fn for batch_size=None (one sample): the worker's resident memory
    (bytes) and pid added."""
    return {**item, "rss": psutil.Process().memory_info().rss, "pid": os.getpid()}


def idle_rss() -> int:
    """The resident memory (bytes) of this process: in a fresh one, what the imports alone take."""
    return psutil.Process().memory_info().rss
