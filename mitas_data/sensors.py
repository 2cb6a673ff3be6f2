"""The one sensor vocabulary: names, order, letters, parsing, input shapes and display names.

Every layer (windows, datasets, models, training, evaluation, viz) asks this module; none keeps a
list of its own. Sensors are named by their batch keys:

======== ====== ==================== ============================================ ===========
key      letter display name         model input (float32, channels first)        range
======== ====== ==================== ============================================ ===========
wrist    V      vision               (6, 128, 128): 2 RGB frames on channels      [0, 1]
gelsight G      gelsight             (6, 120, 160): 2 RGB frames on channels      [0, 1]
evetac   E      evetac               (1, 16, 120, 160): 16 event bins             [−½, ½]
======== ====== ==================== ============================================ ===========

Tokens, windows and report columns always follow the canonical order ``wrist, gelsight,
evetac``. Every sensor subset includes the wrist camera (V): the paper's variants are V, V+G,
V+E and V+G+E, and observation times and the target's position come from the camera.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from mitas_data.errors import ConfigError

#: Sensor keys in canonical order (tokens and report columns follow it).
SENSORS: Final = ("wrist", "gelsight", "evetac")
#: One-letter names, as in the paper's tables (V = vision = the wrist camera).
LETTERS: Final = {"V": "wrist", "G": "gelsight", "E": "evetac"}
#: Names in reports and plots (the paper calls the wrist camera "vision").
DISPLAY_NAMES: Final = {"wrist": "vision", "gelsight": "gelsight", "evetac": "evetac"}
#: Model input per sensor at the default window parameters, channels first, no batch axis.
INPUT_SHAPES: Final = {
    "wrist": (6, 128, 128),  # 2 RGB frames stacked on channels, [0, 1]
    "gelsight": (6, 120, 160),  # 2 RGB frames stacked on channels, [0, 1]
    "evetac": (1, 16, 120, 160),  # 16 event frames, [-0.5, 0.5], 0 = no event
}
#: The sensor subsets the paper evaluates, by label.
SUBSETS: Final = ("V", "V+G", "V+E", "V+G+E")


def parse_sensors(spec: str | Sequence[str]) -> tuple[str, ...]:
    """Sensor keys in canonical order from ``"V+G+E"``, ``"wrist,gelsight"`` or a list of keys
    or letters. Raises :class:`~mitas_data.errors.ConfigError` (field ``sensors``) for unknown,
    repeated or missing names and for a subset without the wrist camera."""
    if isinstance(spec, str):
        items = [p.strip() for p in spec.replace(",", "+").split("+") if p.strip()]
    else:
        items = [str(p).strip() for p in spec]
    keys: list[str] = []
    for raw in items:
        key = LETTERS.get(raw.upper(), raw) if len(raw) == 1 else raw.lower()
        if key not in SENSORS:
            raise ConfigError(
                f"unknown sensor {raw!r}",
                field="sensors",
                hint="use V, G, E or wrist, gelsight, evetac",
            )
        if key in keys:
            raise ConfigError(f"sensor {raw!r} listed twice", field="sensors")
        keys.append(key)
    if not keys:
        raise ConfigError("no sensor given", field="sensors", hint="for example V+G+E")
    if "wrist" not in keys:
        raise ConfigError(
            "every sensor subset includes the wrist camera (V)",
            field="sensors",
            hint=f"one of {', '.join(SUBSETS)}",
        )
    return tuple(s for s in SENSORS if s in keys)


def sensors_label(sensors: Sequence[str]) -> str:
    """``("wrist", "gelsight")`` → ``"V+G"`` (canonical order)."""
    inv = {v: k for k, v in LETTERS.items()}
    return "+".join(inv[s] for s in SENSORS if s in sensors)


__all__ = [
    "DISPLAY_NAMES",
    "INPUT_SHAPES",
    "LETTERS",
    "SENSORS",
    "SUBSETS",
    "parse_sensors",
    "sensors_label",
]
