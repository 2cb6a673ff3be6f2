"""Shared builders for the evaluation tests: a tiny trained run and its export, and the
example scripts loaded as modules."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from mitas_data.evaluation.onnx_export import export_onnx
from mitas_data.sim import record_sim
from mitas_data.training.config import TrainConfig
from mitas_data.training.loop import train

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load_example(name: str) -> ModuleType:
    """examples/<name>.py imported as the module ``name`` (the examples are scripts, not a
    package)."""
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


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
