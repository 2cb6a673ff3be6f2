"""The demo's training options are the ones the example file documents."""

from __future__ import annotations

import tomllib
from pathlib import Path

from mitas_cli.pipeline import DEMO_TRAIN_OPTIONS
from mitas_data.training.config import TrainConfig

ROOT = Path(__file__).resolve().parents[2]


def test_example_toml_equals_demo_options() -> None:
    example = tomllib.loads((ROOT / "examples" / "train_tiny.toml").read_text())
    assert example == DEMO_TRAIN_OPTIONS
    assert TrainConfig.from_toml(ROOT / "examples" / "train_tiny.toml") == TrainConfig.from_dict(
        DEMO_TRAIN_OPTIONS
    )
