"""MiTaS models: CNN stems + transformer fusion + DiT flow-matching head, and the baselines.

Importing this package imports torch (``import mitas_data`` alone does not).

    from mitas_data.model import build_model, preset
    model = build_model(preset("mitas", sensors="V+G+E"))
    loss = model.loss(batch, generator=g)              # training
    actions = model.sample(obs, steps=10, generator=g)  # (B, 16, 4) in normalised units
"""

from __future__ import annotations

from mitas_data.model.config import (
    MODEL_KINDS,
    ModelConfig,
    preset,
)
from mitas_data.model.policy import AttentionCapture, MitasPolicy


def build_model(config: ModelConfig) -> MitasPolicy:
    """A freshly initialised policy for ``config``."""
    return MitasPolicy(config)


__all__ = [
    "MODEL_KINDS",
    "AttentionCapture",
    "MitasPolicy",
    "ModelConfig",
    "build_model",
    "preset",
]
