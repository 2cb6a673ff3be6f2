"""The loss of one training step's shard: per-sample random draws and the DDP scaling.

Every random draw of a step is a pure function of ``(seed, step, global position)``: the
flow-matching noise ``x0`` and time ``t`` of each sample, the Evetac augmentation of each sample
(:func:`augment_events`), and the co-training or Evetac-dropout split (which samples of the
global batch are trained without Evetac). So a global batch split
across ``torchrun`` processes draws exactly what one process draws for the whole batch, and the
all-reduced gradient equals the one-process gradient.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.distributed as dist
from torch import nn

from mitas_data.functional.events import DEFAULT_EVENT_SCALE
from mitas_data.model.policy import evetac_drop
from mitas_data.training.config import TrainConfig
from mitas_data.training.distributed import Dist, unwrap
from mitas_data.training.sampling import step_generator

_SALT_COTRAIN = 1  # step_generator salt of the co-training split
_SALT_NOISE = 10_000  # + global position: the flow-matching draws of one sample
_SALT_EVENTS = 1 << 30  # + global position: the Evetac augmentation of one sample
_ON_FRACTION = 0.6  # share of ON among the added events (the sim's leak noise, EvetacConfig)


def sample_noise(
    seed: int, step: int, positions: range, *, horizon: int, action_dim: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flow-matching draws (x0 (B, H, d_a), t (B,)) of the given positions of a step's global
    batch: each a pure function of (seed, step, position)."""
    x0, t = [], []
    for pos in positions:
        g = step_generator(seed, step, _SALT_NOISE + pos)
        x0.append(torch.randn(horizon, action_dim, generator=g))
        t.append(torch.rand(1, generator=g))
    return torch.stack(x0), torch.cat(t)


def augment_events(
    frames: torch.Tensor,
    seed: int,
    step: int,
    positions: range,
    *,
    drop: float,
    noise: float,
    scale: float = DEFAULT_EVENT_SCALE,
) -> torch.Tensor:
    """Stacked Evetac frames (B, 1, T, H, W) in [-1/2, 1/2] with each event (non-zero element)
    removed with probability ``drop``, and spurious events of ``±scale`` (ON with probability
    0.6) added to about a share ``noise`` of the elements (Poisson count, uniform places; those
    that land on an event are not added); a new tensor. Sample ``i``'s draws are a pure function
    of (seed, step, positions[i])."""
    out = frames.detach().clone()
    flat = out.reshape(out.shape[0], -1)
    n = flat.shape[1]
    for i, pos in enumerate(positions):
        g = step_generator(seed, step, _SALT_EVENTS + pos)
        row = flat[i]
        if drop > 0:
            idx = torch.nonzero(row, as_tuple=True)[0]
            gone = torch.rand(idx.numel(), generator=g) < drop
            row[idx[gone.to(row.device)]] = 0.0
        if noise > 0:
            k = int(torch.poisson(torch.tensor([noise * n], dtype=torch.float64), g).item())
            at = torch.randint(0, n, (k,), generator=g)
            sign = torch.where(torch.rand(k, generator=g) < _ON_FRACTION, scale, -scale)
            at, sign = at.to(row.device), sign.to(row.device, row.dtype)
            free = row[at] == 0
            row[at[free]] = sign[free]
    return out


def policy_loss(
    model: nn.Module, batch: Mapping[str, torch.Tensor], config: TrainConfig, step: int, env: Dist
) -> torch.Tensor:
    """The loss of this process's shard of step ``step``'s global batch.

    Under DDP the shard's masked mean is rescaled by its share of the global mask count (summed
    across processes), so the all-reduced gradient equals that of the global batch's loss.
    """
    n = int(batch["action"].shape[0])
    per = config.batch_size // env.world
    positions = range(env.rank * per, env.rank * per + n)
    policy = unwrap(model)
    cfg = policy.config
    noise, t = sample_noise(
        config.seed, step, positions, horizon=cfg.horizon, action_dim=cfg.action_dim
    )
    dev = batch["action"].device
    if "evetac" in batch and (config.event_drop > 0 or config.event_noise > 0):
        batch = {
            **batch,
            "evetac": augment_events(
                batch["evetac"],
                config.seed,
                step,
                positions,
                drop=config.event_drop,
                noise=config.event_noise,
                scale=config.window_config().event_scale,
            ),
        }
    kwargs: dict[str, torch.Tensor] = {"noise": noise.to(dev), "t": t.to(dev)}
    if cfg.cotrain or cfg.evetac_dropout > 0:  # the global batch's split, this shard's part
        split = evetac_drop(
            config.batch_size, cfg, generator=step_generator(config.seed, step, _SALT_COTRAIN)
        )
        kwargs["drop_evetac"] = split[positions.start : positions.stop]
    if not isinstance(model, nn.parallel.DistributedDataParallel):
        return policy.loss(batch, **kwargs)  # type: ignore[arg-type]
    mask = batch.get("action_mask")
    count = (mask.sum() if mask is not None else torch.tensor(n * cfg.horizon)).to(torch.float64)
    total = count.clone()
    dist.all_reduce(total)
    loss: torch.Tensor = model(batch, **kwargs)
    return loss * (count * env.world / total.clamp_min(1.0)).to(loss.dtype)
