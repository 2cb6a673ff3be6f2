"""examples/evidence.py: the warm-start recipes it reads, frozen or not."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from mitas_data.errors import ConfigError
from mitas_data.training.config import TrainConfig

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("evidence", EXAMPLES / "evidence.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    ("recipe", "frozen"),
    [("train_evidence_warm_gentle.toml", False), ("train_evidence_frozen.toml", True)],
)
def test_a_warm_recipe_resolves_with_its_source(recipe: str, frozen: bool, tmp_path: Path) -> None:
    cfg = _module().warm_config(EXAMPLES / recipe, tmp_path / "runs" / "V+G")
    assert cfg.freeze_copied is frozen and cfg.init_from == str(tmp_path / "runs" / "V+G")
    assert cfg.sensors == "V+G+E" and not cfg.cotrain


def test_a_frozen_recipe_without_a_source_is_refused() -> None:
    with pytest.raises(ConfigError, match="init_from"):
        TrainConfig.from_toml(EXAMPLES / "train_evidence_frozen.toml", sensors="V+G+E")
