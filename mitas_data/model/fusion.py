"""Token embeddings and the pre-norm transformer used for sensor fusion.

Every sensor token z_i gets a learned position vector for its place in that sensor's grid and a
learned modality vector: z'_i = z_i + p_g(i) + e_s(i). ``extra_tokens`` learned tokens (the paper's
4 per observation) are appended after the sensor tokens. The fusion encoder is a stack of pre-norm
layers (LN -> multi-head self-attention -> residual, LN -> GELU MLP -> residual) with full
attention across all sensors, and a final LayerNorm.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class Attention(nn.Module):
    """Multi-head self-attention (fused qkv projection, scaled dot product)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        """x (B, N, D); mask (B or 1, 1, N, N) bool, True = may attend."""
        b, n, d = x.shape
        qkv = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2], attn_mask=mask)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class Mlp(nn.Module):
    """Linear -> GELU -> Linear."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class EncoderLayer(nn.Module):
    """Pre-norm transformer encoder layer."""

    def __init__(self, dim: int, heads: int, hidden: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, hidden)

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        x = x + self.attn(self.norm1(x), mask)
        return x + self.mlp(self.norm2(x))


class Encoder(nn.Module):
    """``depth`` encoder layers and a final LayerNorm."""

    def __init__(self, dim: int, heads: int, hidden: int, depth: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(dim, heads, hidden) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)


class SensorEmbedding(nn.Module):
    """Learned grid position embedding (N, D) and modality embedding (D) for one sensor."""

    def __init__(self, tokens: int, dim: int) -> None:
        super().__init__()
        self.pos = nn.Parameter(torch.zeros(1, tokens, dim))
        self.modality = nn.Parameter(torch.zeros(1, 1, dim))
        nn.init.normal_(self.pos, std=0.02)
        nn.init.normal_(self.modality, std=0.02)

    def forward(self, z: Tensor) -> Tensor:
        return z + self.pos + self.modality


def init_linear(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases for every Linear in ``module`` (DiT/ViT init)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
