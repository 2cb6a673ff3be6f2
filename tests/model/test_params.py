"""Parameter and token counts against the paper's table (appendix, 'Parameter count')."""

from __future__ import annotations

import pytest

from mitas_data.model import build_model, preset

# model, sensors, co-train, perception, total, tokens/obs (paper)
PAPER = [
    ("vit-cnn", "V", False, 3_079_232, 16_780_740, 260),
    ("vit", "V", False, 4_051_328, 17_752_836, 260),
    ("sparsh-x", "V+G", False, 9_398_744, 23_100_252, 448),
    ("sparsh-x", "V+G", True, 15_500_056, 29_201_564, 448),
    ("sparsh-x", "V+G+E", False, 15_500_056, 29_201_564, 640),
    ("mitas", "V+E", False, 8_769_280, 22_470_788, 452),
    ("mitas", "V+G", False, 5_074_776, 18_776_284, 452),
    ("mitas", "V+G", True, 10_764_824, 24_466_332, 452),
    ("mitas", "V+G+E", False, 10_764_824, 24_466_332, 644),
]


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
