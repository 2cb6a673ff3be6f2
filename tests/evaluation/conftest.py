"""Shared fixtures' builder for the evaluation tests: a tiny trained run and its export."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mitas_data.evaluation.onnx_export import export_onnx
from mitas_data.sim import record_sim
from mitas_data.training.config import TrainConfig
from mitas_data.training.loop import train


def train_tiny_run(
    root: Path, *, sensors: str, episodes: int, seed: int, model_options: dict[str, Any]
) -> tuple[Path, Path, Path]:
    """(episodes, run, exported .onnx with K = 4) under ``root``: a tiny ``sensors`` run trained
    at a high learning rate for 3 steps, so that every layer holds non-trivial weights."""
    record_sim(root / "eps", task="key_insertion", episodes=episodes, seed=seed)
    cfg = TrainConfig(
        preset="tiny",
        sensors=sensors,
        steps=3,
        batch_size=4,
        val_fraction=0.0,
        lr_policy=2e-2,
        lr_encoder=2e-2,
        warmup_steps=1,
        model_options=model_options,
    )
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MITAS_CACHE_DIR", str(root / "cache"))
        train([root / "eps"], root / "run", cfg)
    export_onnx(root / "run", root / "policy.onnx", flow_steps=4)
    return root / "eps", root / "run", root / "policy.onnx"
