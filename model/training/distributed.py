"""fxh-train under torchrun: the process group, and the few collective steps training needs.

torchrun sets WORLD_SIZE, RANK and LOCAL_RANK (and the rendezvous address) in each process's
environment; with WORLD_SIZE > 1 every process joins one group (nccl on CUDA, gloo on the CPU).
With one process (no torchrun) every method is the identity and nothing is communicated."""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import distributed as tdist
from torch import nn

from fxh_data.errors import FxhError
from fxh_model.checkpoint import CheckpointError
from fxh_model.training.rng import seed_everything


class RankFailed(FxhError):
    """Another process of the same torchrun run failed; its own message says why."""


# How the backends word a collective that lost its peer: gloo's transport ("Connection closed by
# peer", "Connection reset by peer", a read or write that timed out), NCCL's watchdog
_LOST_PEER = ("Connection closed by peer", "Connection reset by peer", "Broken pipe", "Timed out waiting",
              "remote process exited", "NCCL communicator was aborted")


def lost_peer(exc: BaseException, world: int) -> bool:
    """Whether ``exc``, raised inside training with ``world`` processes, is a collective's word on
    another process that died (killed, out of memory, its node gone): torch raises those as a
    RuntimeError (DistBackendError where it knows) whose text names the transport's failure."""
    if world == 1 or not isinstance(exc, RuntimeError):
        return False
    return isinstance(exc, getattr(tdist, "DistBackendError", ())) or any(w in str(exc) for w in _LOST_PEER)


def peer_words(exc: BaseException) -> str:
    """The transport's own sentence, without the source location gloo puts before it."""
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return re.sub(r"^\[[^\]]*\]\s*", "", first).split(". ")[0][:200]


@dataclass
class Distributed:
    rank: int
    world: int
    device: torch.device
    owns_group: bool = False  # this object started the process group, so it ends it

    @classmethod
    def start(cls, device: torch.device) -> Distributed:
        """This process's place in the run: (0, 1) without torchrun. Under torchrun with CUDA each
        process takes the GPU of its LOCAL_RANK unless the device names one."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world == 1:
            return cls(0, 1, device)
        if device.type == "cuda" and device.index is None:
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        owns = not tdist.is_initialized()
        if owns:
            tdist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        return cls(tdist.get_rank(), tdist.get_world_size(), device, owns)

    def stop(self) -> None:
        if self.owns_group:
            tdist.destroy_process_group()

    def _gather(self, value: int) -> list[int]:
        t = torch.tensor([value], dtype=torch.int64, device=self.device)
        out = [torch.zeros_like(t) for _ in range(self.world)]
        tdist.all_gather(out, t)
        return [int(x) for x in out]

    def agree(self, fn: Callable, code: Callable, run: str):
        """``fn()`` on every process, which must agree on ``code(result)`` (a checkpoint's epoch, 0
        for none): a process that sees no checkpoint where rank 0 sees one would train other
        weights. Every process raises when one fails (its own error, or ``RankFailed``)."""
        try:
            result, mine, error = fn(), None, None
            mine = code(result)
        except Exception as exc:
            result, mine, error = None, -1, exc
        codes = [mine] if self.world == 1 else self._gather(mine)
        if error is not None:
            raise error
        if -1 in codes:
            raise RankFailed(f"process {codes.index(-1)} of this torchrun run failed (its message says why)")
        if len(set(codes)) > 1:
            raise CheckpointError(f"{run}: the torchrun processes see different runs (checkpoints of epochs "
                                  f"{', '.join(map(str, codes))} by rank): --resume needs RUN_DIR at the same path "
                                  "on every node (shared storage)")
        return result

    def wrap(self, module: nn.Module) -> nn.Module:
        """``module`` wrapped in DistributedDataParallel (which first broadcasts rank 0's weights);
        itself with one process. Unused parameters are looked for: layerdrop skips layers at
        random and SpecAugment's embedding is used only when a mask is drawn."""
        if self.world == 1:
            return module
        ids = [self.device.index] if self.device.type == "cuda" else None
        return nn.parallel.DistributedDataParallel(module, device_ids=ids, find_unused_parameters=True)

    def no_sync(self, runner: nn.Module, skip: bool):
        """Inside: no gradient all-reduce (an accumulation step that is not the last)."""
        return runner.no_sync() if skip and self.world > 1 else contextlib.nullcontext()

    def all_true(self, flag: bool) -> bool:
        if self.world == 1:
            return flag
        t = torch.tensor([int(flag)], dtype=torch.int64, device=self.device)
        tdist.all_reduce(t, op=tdist.ReduceOp.MIN)
        return bool(t.item())

    def share(self, items: list) -> list:
        """This process's share of ``items``: every world-th from its rank on (all of them with one
        process); the shares of all ranks partition ``items``."""
        return items[self.rank::self.world]

    def sum(self, total: float, count: int) -> tuple[float, int]:
        """(Σ total, Σ count) over the processes."""
        if self.world == 1:
            return total, count
        t = torch.tensor([total, count], dtype=torch.float64, device=self.device)
        tdist.all_reduce(t)
        return float(t[0]), int(t[1])

    def sum_vector(self, totals: torch.Tensor, count: int) -> tuple[torch.Tensor, int]:
        """(Σ totals, Σ count) over the processes; ``totals``: (n,) float64 on the CPU."""
        if self.world == 1:
            return totals, count
        t = torch.cat([totals, torch.tensor([count], dtype=torch.float64)]).to(self.device)
        tdist.all_reduce(t)
        t = t.cpu()
        return t[:-1], int(t[-1])

    def seed_epoch(self, seed: int, epoch: int) -> None:
        """With several processes, each draws its own dropout and masks: every generator seeded
        from (seed, epoch, rank) at the start of each epoch, so a resumed run (which resumes at an
        epoch's start) draws what the uninterrupted one drew. One process: untouched (it resumes
        from its checkpointed generators)."""
        if self.world > 1:
            seed_everything(int(np.random.SeedSequence([seed, epoch, self.rank]).generate_state(1, np.uint64)[0]
                                % 2**63))
