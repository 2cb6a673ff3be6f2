"""MiTaS perception encoder: CNN stems + embeddings + extra tokens + transformer fusion.

Tokens are concatenated in the fixed sensor order wrist, gelsight, evetac, followed by the
``extra_tokens`` learned tokens; with the paper's grids that is 256 + 192 + 192 + 4 = 644 tokens for
V+G+E. The encoder holds one branch (stem + embedding) per sensor it was built with and can run
on any subset of them: co-trained models run without Evetac simply by leaving that branch out.
The vision-only ViT-CNN baseline is this encoder with the wrist branch alone.

Stem centring (``ModelConfig.centre_stems``): each stem's output token map has a running mean
(an EMA over training steps, one buffer (1, N, D) per sensor, saved with the weights) subtracted
before the position and modality embeddings are added. Without it, what every observation
shares (the fingers in the wrist view, the gel at rest) grows during training until it drowns
what differs: measured on a tiny V+G policy after 2,500 steps, the conditioning tokens varied
across observations by 1.1 % of their spread (59 % at initialisation), the head's output no
longer depended on the observation (2e-5 change for permuted inputs against 0.13 for another
noise draw, on training windows); with centring 68 % and 0.048 against 0.092
(docs/evidence/key_insertion-kicks). The mean is a training
statistic, not a function of the batch: a sample's tokens never depend on the other samples,
and the update (:meth:`MitasEncoder.update_centres`, once per optimiser step) averages over
the global batch when training runs in several processes.

The trainer scales the momentum by the learning-rate factor (``TrainConfig.centre_with_lr``):
centring hides a stem's mean output from the loss except through the running mean's lag, so a
constant offset the net wants in its tokens is bought by the mean running ahead of the running
mean. Measured on a tiny V+G policy trained at a constant momentum
(docs/evidence/key_insertion-paced): the GelSight stem's mean grew to norm 10,800 (per-sample
spread about 21), the running mean trailed it by 49 at step 2,500, and as the learning rate
decayed the weights stopped while the running mean caught up (3.5 behind at step 3,000): the
offset the net relied on vanished and the loss rose from 0.29 to 0.67 (0.29 -> 1.16 at step
2,500 with the exact mean put in). Moving the running mean at the pace of the weights keeps the
lag the net was trained with.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import torch
import torch.distributed as dist
from torch import Tensor, nn

from mitas_data.errors import DataError
from mitas_data.model.config import TOKEN_GRIDS, ModelConfig
from mitas_data.model.fusion import Encoder, SensorEmbedding, init_linear
from mitas_data.model.stems import Stem2d, Stem3d, drop_isolated_events
from mitas_data.sensors import INPUT_SHAPES


def check_obs(obs: Mapping[str, Tensor], sensors: tuple[str, ...]) -> int:
    """Check ``obs`` holds every sensor of ``sensors`` with its shape; return the batch size."""
    batch: int | None = None
    for s in sensors:
        x = obs.get(s)
        if x is None:
            raise DataError(f"observation lacks {s!r}", stream=s)
        if tuple(x.shape[1:]) != INPUT_SHAPES[s]:
            raise DataError(
                f"{s} has shape {tuple(x.shape)}, expected (B, *{INPUT_SHAPES[s]})",
                stream=s,
            )
        if batch is not None and x.shape[0] != batch:
            raise DataError(f"batch size {x.shape[0]} != {batch} of the other sensors", stream=s)
        batch = int(x.shape[0])
    if batch is None:
        raise DataError("no sensor to encode")
    return batch


class MitasEncoder(nn.Module):
    """obs -> conditioning tokens (B, N, D)."""

    centre_updates: Tensor  # buffer (with stem centring): optimiser steps folded in so far

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d = config.dim
        self.sensors = config.model_sensors
        self.extra_count = config.extra_tokens
        stems: dict[str, nn.Module] = {}
        embeds: dict[str, nn.Module] = {}
        for s in self.sensors:
            widths = config.stem_widths[s]
            if s == "wrist":
                stems[s] = Stem2d(6, widths, d, final_kernel=(3, 3), groups=config.norm_groups)
            elif s == "gelsight":
                stems[s] = Stem2d(6, widths, d, final_kernel=(4, 5), groups=config.norm_groups)
            else:
                stems[s] = Stem3d(widths, d, groups=config.norm_groups)
            rows, cols = TOKEN_GRIDS[s]
            embeds[s] = SensorEmbedding(rows * cols, d)
        self.stems = nn.ModuleDict(stems)
        self.embeds = nn.ModuleDict(embeds)
        self.extra = nn.Parameter(torch.zeros(1, config.extra_tokens, d))
        nn.init.normal_(self.extra, std=0.02)
        self.fusion = Encoder(d, config.heads, config.mlp_hidden, config.fusion_depth)
        init_linear(self.fusion)
        self.centred = config.centre_stems
        self.denoise = config.evetac_denoise
        self.momentum = config.centre_momentum
        # the training steps' sum and count of stem token maps since the last update, per sensor
        self._acc: dict[str, tuple[Tensor, int]] = {}
        self._restart: set[str] = set()  # centres the next update sets to its mean
        self._held: set[str] = set()  # centres no update moves
        if self.centred:
            for s in self.sensors:
                rows, cols = TOKEN_GRIDS[s]
                self.register_buffer(f"centre_{s}", torch.zeros(1, rows * cols, d))
            self.register_buffer("centre_updates", torch.zeros((), dtype=torch.long))

    def _stem(self, obs: Mapping[str, Tensor], sensor: str) -> Tensor:
        """One sensor's stem output (B, N, D), centred when the model centres."""
        x = obs[sensor]
        if sensor == "evetac" and self.denoise:
            x = drop_isolated_events(x)
        z: Tensor = self.stems[sensor](x)
        if not self.centred:
            return z
        if self.training and torch.is_grad_enabled():
            total, n = self._acc.get(sensor, (torch.zeros_like(z[:1]), 0))
            self._acc[sensor] = (total + z.detach().sum(0, keepdim=True), n + z.shape[0])
        centre: Tensor = getattr(self, f"centre_{sensor}")
        return z - centre

    @torch.no_grad()
    def update_centres(self, *, rate: float = 1.0) -> None:
        """Fold the stem outputs seen since the last call into the running means at momentum
        ``rate * centre_momentum``. The first update of a model takes the mean as it is, and so
        does the first update after :meth:`restart_centres` for the sensors named there; the
        sensors of :meth:`hold_centres` keep their centres. Call once per optimiser step on
        every process."""
        if not self.centred:
            return
        world = dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1
        first = int(self.centre_updates) == 0
        m = self.momentum * min(max(rate, 0.0), 1.0)
        for s in self.sensors:
            centre: Tensor = getattr(self, f"centre_{s}")
            total, n = self._acc.get(s, (torch.zeros_like(centre), 0))
            count = torch.tensor([float(n)], device=centre.device)
            if world:  # every process calls this once per step, with or without samples
                dist.all_reduce(total)
                dist.all_reduce(count)
            if float(count) > 0 and s not in self._held:
                centre.lerp_(total / count, 1.0 if first or s in self._restart else m)
                self._restart.discard(s)
        self._acc.clear()
        self.centre_updates += 1

    def restart_centres(self, sensors: Iterable[str]) -> None:
        """Have the next :meth:`update_centres` set the centres of ``sensors`` to that step's
        mean stem output, as a model's first update does; the other centres keep their pace.
        For a warm start (``mitas_data.training.warm``): the copied stems keep the running mean
        they were trained with, and a fresh stem's centre starts from its own outputs."""
        self._restart |= set(sensors) & set(self.sensors)

    def hold_centres(self, sensors: Iterable[str]) -> None:
        """Keep the centres of ``sensors`` as they are in every later update (the stems of a
        frozen warm start: their weights do not move, so neither does the offset they were
        trained with)."""
        self._held |= set(sensors) & set(self.sensors)

    def token_modalities(self, sensors: tuple[str, ...]) -> tuple[str, ...]:
        """Modality of every output token: sensor names and ``extra``."""
        out: list[str] = []
        for s in sensors:
            rows, cols = TOKEN_GRIDS[s]
            out += [s] * (rows * cols)
        return (*out, *(["extra"] * self.extra_count))

    def stem_tokens(self, obs: Mapping[str, Tensor], sensor: str) -> Tensor:
        """One sensor's tokens before fusion (B, rows·cols, D): its stem and embedding."""
        return self.embeds[sensor](self._stem(obs, sensor))  # type: ignore[no-any-return]

    def fuse(self, tokens: list[Tensor]) -> Tensor:
        """The sensors' ``stem_tokens`` (each (B, n_s, D), canonical order) -> the conditioning
        tokens (B, N, D): the extra tokens appended, then the fusion layers."""
        # the batch size from a tensor, not an int: a traced (ONNX) graph keeps it dynamic
        extra = self.extra.expand(tokens[0].shape[0], -1, -1)
        return self.fusion(torch.cat([*tokens, extra], dim=1))  # type: ignore[no-any-return]

    def forward(self, obs: Mapping[str, Tensor], sensors: tuple[str, ...]) -> Tensor:
        check_obs(obs, sensors)
        return self.fuse([self.stem_tokens(obs, s) for s in sensors])
