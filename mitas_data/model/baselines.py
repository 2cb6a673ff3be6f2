"""The paper's baseline encoders; all feed the same DiT head as MiTaS.

* ``SparshEncoder`` (Sparsh-X style): per modality a ViT tokenizer (wrist 8x8 and GelSight 10x10
  patches; Evetac 2x10x10 tubelets with the 8 time slices folded into D), position + modality
  embedding, ``sparsh_uni_depth`` (8) unimodal layers, then ``sparsh_fusion_depth`` (4) fusion
  layers with attention bottlenecks (Nagrani et al. 2021): each modality has its own layer that
  attends over [its tokens ; the shared bottleneck tokens], and the bottleneck tokens are
  averaged over the modalities after every fusion layer, so information crosses modalities only
  through the bottleneck. The head sees every modality's tokens (448 for V+G, 640 for V+G+E).
* ``VitEncoder`` (ViT): the Sparsh-X wrist tokenizer, the MiTaS extra tokens and ``vit_depth``
  pre-norm layers (260 tokens).
* ViT-CNN is ``MitasEncoder`` with the wrist branch alone (see ``encoder.py``).

Layer widths are fitted to the paper's parameter counts (``config.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import cast

import torch
from torch import Tensor, nn

from mitas_data.model.config import TOKEN_GRIDS, ModelConfig
from mitas_data.model.encoder import check_obs
from mitas_data.model.fusion import Encoder, EncoderLayer, SensorEmbedding, init_linear
from mitas_data.model.stems import PatchTokenizer, TubeletTokenizer


def _tokenizer(config: ModelConfig, sensor: str) -> nn.Module:
    if sensor == "evetac":
        return TubeletTokenizer(config.sparsh_evetac_width, config.dim)
    return PatchTokenizer(6, config.patch[sensor], config.dim)


def _grid(sensor: str) -> int:
    rows, cols = TOKEN_GRIDS[sensor]
    return rows * cols


class VitEncoder(nn.Module):
    """Vision-only ViT: wrist patches + extra tokens -> ``vit_depth`` layers."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d = config.dim
        self.sensors: tuple[str, ...] = ("wrist",)
        self.extra_count = config.extra_tokens
        self.tokenizer = _tokenizer(config, "wrist")
        self.embed = SensorEmbedding(_grid("wrist"), d)
        self.extra = nn.Parameter(torch.zeros(1, config.extra_tokens, d))
        nn.init.normal_(self.extra, std=0.02)
        self.encoder = Encoder(d, config.heads, config.vit_mlp_hidden, config.vit_depth)
        init_linear(self.encoder)

    def token_modalities(self, sensors: tuple[str, ...]) -> tuple[str, ...]:
        return ("wrist",) * _grid("wrist") + ("extra",) * self.extra_count

    def forward(self, obs: Mapping[str, Tensor], sensors: tuple[str, ...]) -> Tensor:
        batch = check_obs(obs, sensors)
        z = self.embed(self.tokenizer(obs["wrist"]))
        return self.encoder(torch.cat([z, self.extra.expand(batch, -1, -1)], dim=1))


class SparshEncoder(nn.Module):
    """Sparsh-X style multimodal encoder with bottleneck fusion."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        d, h, hid = config.dim, config.heads, config.sparsh_mlp_hidden
        self.sensors = config.model_sensors
        self.tokenizers = nn.ModuleDict({s: _tokenizer(config, s) for s in self.sensors})
        self.embeds = nn.ModuleDict({s: SensorEmbedding(_grid(s), d) for s in self.sensors})
        self.unimodal = nn.ModuleDict(
            {
                s: nn.ModuleList(EncoderLayer(d, h, hid) for _ in range(config.sparsh_uni_depth))
                for s in self.sensors
            }
        )
        self.fusion = nn.ModuleDict(
            {
                s: nn.ModuleList(EncoderLayer(d, h, hid) for _ in range(config.sparsh_fusion_depth))
                for s in self.sensors
            }
        )
        self.bottleneck = nn.Parameter(torch.zeros(1, config.sparsh_bottlenecks, d))
        nn.init.normal_(self.bottleneck, std=0.02)
        self.norm = nn.LayerNorm(d)
        self.fusion_depth = config.sparsh_fusion_depth
        init_linear(self)

    def token_modalities(self, sensors: tuple[str, ...]) -> tuple[str, ...]:
        out: list[str] = []
        for s in sensors:
            out += [s] * _grid(s)
        return tuple(out)

    def forward(self, obs: Mapping[str, Tensor], sensors: tuple[str, ...]) -> Tensor:
        batch = check_obs(obs, sensors)
        xs: dict[str, Tensor] = {}
        for s in sensors:
            x = self.embeds[s](self.tokenizers[s](obs[s]))
            for layer in cast(nn.ModuleList, self.unimodal[s]):
                x = layer(x)
            xs[s] = x
        b = self.bottleneck.expand(batch, -1, -1)
        for i in range(self.fusion_depth):
            updates = []
            for s in sensors:
                n = xs[s].shape[1]
                y = cast(nn.ModuleList, self.fusion[s])[i](torch.cat([xs[s], b], dim=1))
                xs[s] = y[:, :n]
                updates.append(y[:, n:])
            b = torch.stack(updates).mean(0)
        return self.norm(torch.cat([xs[s] for s in sensors], dim=1))
