"""Distributed set-up: this process's place in a ``torchrun`` job, the DDP wrapper and the device.

Without ``torchrun`` a run is rank 0 of 1 and nothing here starts a process group. Under
``torchrun`` the process group uses gloo on CPU and nccl on CUDA; each rank reads its shard of
the same global batches (:mod:`mitas_data.training.sampling`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import torch
import torch.distributed as dist
from torch import nn

from mitas_data.model import MitasPolicy


@dataclass(frozen=True, slots=True)
class Dist:
    """This process's place in a torchrun job (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> Dist:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        return cls(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")))

    def device(self, name: str) -> torch.device:
        """The device of this rank: ``cuda:<local rank>`` under torchrun on CUDA, else ``name``."""
        return torch.device(
            f"cuda:{self.local_rank}" if self.world > 1 and name == "cuda" else name
        )

    def init(self, device: torch.device) -> None:
        """Join the process group (gloo on CPU, nccl on CUDA) when there is more than one rank."""
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()


class Objective(nn.Module):
    """Stateless adapter that exposes the policy's loss as ``forward``, so that DDP (which
    all-reduces gradients in its forward/backward hooks) can call it."""

    def __init__(self, policy: MitasPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, batch: Mapping[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        return self.policy.loss(batch, **kwargs)


def wrap(policy: MitasPolicy, env: Dist, device: torch.device) -> nn.Module:
    """The module the loop calls: the policy itself, or DDP over its :class:`Objective`."""
    if env.world == 1:
        return policy
    ids = [device.index] if device.type == "cuda" else None
    # a co-training (or Evetac-dropout) shard may hold no sample with Evetac: its stem then
    # gets no gradient there
    cfg = policy.config
    unused = cfg.cotrain or cfg.evetac_dropout > 0
    return nn.parallel.DistributedDataParallel(
        Objective(policy), device_ids=ids, find_unused_parameters=unused
    )


def unwrap(model: nn.Module) -> MitasPolicy:
    """The policy inside a DDP-wrapped :class:`Objective` (or the policy itself)."""
    if isinstance(model, nn.parallel.DistributedDataParallel):
        return cast(MitasPolicy, model.module.policy)
    return cast(MitasPolicy, model)
