"""MiTaS perception encoder: CNN stems + embeddings + extra tokens + transformer fusion.

Tokens are concatenated in the fixed sensor order wrist, gelsight, evetac, followed by the
``extra_tokens`` learned tokens; with the paper's grids that is 256 + 192 + 192 + 4 = 644 tokens for
V+G+E. The encoder holds one branch (stem + embedding) per sensor it was built with and can run
on any subset of them: co-trained models run without Evetac simply by leaving that branch out.
The vision-only ViT-CNN baseline is this encoder with the wrist branch alone.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn

from mitas_data.errors import DataError
from mitas_data.model.config import TOKEN_GRIDS, ModelConfig
from mitas_data.model.fusion import Encoder, SensorEmbedding, init_linear
from mitas_data.model.stems import Stem2d, Stem3d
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

    def token_modalities(self, sensors: tuple[str, ...]) -> tuple[str, ...]:
        """Modality of every output token: sensor names and ``extra``."""
        out: list[str] = []
        for s in sensors:
            rows, cols = TOKEN_GRIDS[s]
            out += [s] * (rows * cols)
        return (*out, *(["extra"] * self.extra_count))

    def stem_tokens(self, obs: Mapping[str, Tensor], sensor: str) -> Tensor:
        """One sensor's tokens before fusion (B, rows·cols, D): its stem and embedding."""
        return self.embeds[sensor](self.stems[sensor](obs[sensor]))  # type: ignore[no-any-return]

    def forward(self, obs: Mapping[str, Tensor], sensors: tuple[str, ...]) -> Tensor:
        batch = check_obs(obs, sensors)
        tokens = [self.embeds[s](self.stems[s](obs[s])) for s in sensors]
        tokens.append(self.extra.expand(batch, -1, -1))
        return self.fusion(torch.cat(tokens, dim=1))
