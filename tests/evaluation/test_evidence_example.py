"""examples/evidence.py: the warm-start recipes it reads, frozen or not."""

from __future__ import annotations

from pathlib import Path

import pytest

from mitas_data.errors import ConfigError
from mitas_data.training.config import TrainConfig

from .conftest import EXAMPLES, load_example


@pytest.mark.parametrize(
    ("recipe", "frozen"),
    [("train_evidence_warm_gentle.toml", False), ("train_evidence_frozen.toml", True)],
)
def test_a_warm_recipe_resolves_with_its_source(recipe: str, frozen: bool, tmp_path: Path) -> None:
    cfg = load_example("evidence").warm_config(EXAMPLES / recipe, tmp_path / "runs" / "V+G")
    assert cfg.freeze_copied is frozen and cfg.init_from == str(tmp_path / "runs" / "V+G")
    assert cfg.sensors == "V+G+E" and not cfg.cotrain


def test_a_frozen_recipe_without_a_source_is_refused() -> None:
    with pytest.raises(ConfigError, match="init_from"):
        TrainConfig.from_toml(EXAMPLES / "train_evidence_frozen.toml", sensors="V+G+E")
