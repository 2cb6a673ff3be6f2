"""Parameter and token counts against the paper's table (appendix, 'Parameter count')."""

from __future__ import annotations

import pytest

from mitas_data.model import build_model, preset
from mitas_data.model.paper import PAPER_PARAMETERS

PAPER = PAPER_PARAMETERS


@pytest.mark.parametrize(("model", "sensors", "cotrain", "perc", "total", "tokens"), PAPER)
def test_counts_match_paper(
    model: str, sensors: str, cotrain: bool, perc: int, total: int, tokens: int
) -> None:
    policy = build_model(preset(model, sensors=sensors, cotrain=cotrain))
    n = policy.count_parameters()
    assert abs(n["perception"] - perc) / perc < 0.01
    assert abs(n["total"] - total) / total < 0.01
    assert n["head"] == 13_701_508  # the paper's head, exactly
    assert policy.config.tokens_per_obs() == tokens
    assert len(policy.token_modalities()) == tokens


def test_deployed_cotrain_has_no_evetac_branch() -> None:
    cot = build_model(preset("mitas", sensors="V+G", cotrain=True))
    dep = cot.deployed()
    assert not any("evetac" in k for k in dep.state_dict())
    assert dep.count_parameters() == build_model(preset("mitas", sensors="V+G")).count_parameters()
