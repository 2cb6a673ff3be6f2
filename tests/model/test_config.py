from __future__ import annotations

import pytest

from mitas_data.errors import ConfigError
from mitas_data.model import ModelConfig, preset
from mitas_data.sensors import parse_sensors, sensors_label


def test_parse_sensors_canonical_order() -> None:
    assert parse_sensors("E+V") == ("wrist", "evetac")
    assert parse_sensors(("gelsight", "wrist")) == ("wrist", "gelsight")
    assert sensors_label(parse_sensors("v+g+e")) == "V+G+E"


@pytest.mark.parametrize("spec", ["V+X", "V+V", ""])
def test_parse_sensors_rejects(spec: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_sensors(spec)
    assert err.value.field == "sensors"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dim": 250}, "dim"),
        ({"depth": 0}, "depth"),
        ({"time_dim": 127}, "time_dim"),
        ({"model": "resnet"}, "model"),
        ({"model": "vit", "sensors": ("wrist", "gelsight")}, "sensors"),
        ({"cotrain": True}, "cotrain"),  # default sensors include evetac
        (
            {"stem_widths": {"wrist": (8, 16, 30), "gelsight": (8, 8, 8), "evetac": (8, 8, 8)}},
            "stem_widths",
        ),
        ({"mlp_ratio": 0.0}, "mlp_ratio"),
    ],
)
def test_validation_names_field(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as err:
        ModelConfig(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field


def test_presets() -> None:
    assert preset("mitas").sensors == ("wrist", "gelsight", "evetac")
    assert preset("vit").sensors == ("wrist",)
    cot = preset("mitas", sensors="V+G", cotrain=True)
    assert cot.model_sensors == ("wrist", "gelsight", "evetac")
    assert cot.tokens_per_obs() == 452
    assert preset("tiny").dim < preset("mitas").dim
    with pytest.raises(ConfigError) as err:
        preset("big")
    assert err.value.field == "preset"


def test_to_dict_round_trip_through_json() -> None:
    import json

    for cfg in (preset("mitas", sensors="V+G", cotrain=True), preset("tiny"), preset("vit")):
        again = ModelConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
        assert again == cfg
    with pytest.raises(ConfigError) as err:
        ModelConfig.from_dict({"dimension": 3})
    assert err.value.field == "dimension"
