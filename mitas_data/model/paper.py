"""Figures from the MiTaS paper's parameter table (appendix), which the presets reproduce."""

from __future__ import annotations

#: model, sensors, co-train, perception parameters, total parameters, tokens per observation
PAPER_PARAMETERS: list[tuple[str, str, bool, int, int, int]] = [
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
#: parameters of the DiT policy head alone
PAPER_HEAD = 13_701_508
