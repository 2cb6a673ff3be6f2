"""The privileged per-episode quantities that the sim records and a real rig cannot.

Episodes recorded in the simulated rig end with a ``mitas.outcome`` record that holds the
grasp GelSight must reveal: the in-hand pose of the key (``key_insertion``) or of the eraser
(``wiping``), :data:`TARGET_SETS`. ``mitas probe`` regresses them from a policy's features; a
training run may read them out as an auxiliary loss (``ModelConfig.grasp_targets``, reported
apart from plain behaviour cloning). Real and converted episodes do not have them: asking for
them there is a :class:`~mitas_data.errors.DataError` naming what is missing.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode import EpisodeReader
from mitas_data.errors import DataError

#: Privileged per-episode quantities (``mitas.outcome`` keys) and their units, per sim task:
#: the first set whose keys the first episode's outcome record holds is used, and every
#: episode must hold it (:func:`targets_of`, :func:`privileged_targets`).
TARGET_SETS: dict[str, dict[str, str]] = {
    "key_insertion": {"in_hand_u_mm": "mm", "in_hand_v_mm": "mm", "in_hand_yaw_deg": "deg"},
    "wiping": {"in_hand_u_mm": "mm", "in_hand_tilt_deg": "deg"},  # the eraser's in-hand pose
}
#: the key-insertion set (the default of :func:`privileged_targets`)
TARGETS: dict[str, str] = TARGET_SETS["key_insertion"]


def _outcome(path: Path) -> dict[str, str]:
    with EpisodeReader(path) as ep:
        return dict(ep.outcome or {})


def targets_of(paths: Sequence[Path]) -> dict[str, str]:
    """The :data:`TARGET_SETS` entry that the first episode's outcome record holds (the
    key-insertion set when none: :func:`privileged_targets` then names what is missing)."""
    outcome = _outcome(paths[0]) if paths else {}
    return next((t for t in TARGET_SETS.values() if all(k in outcome for k in t)), TARGETS)


def privileged_targets(
    paths: Sequence[Path], targets: dict[str, str] | Sequence[str] | None = None
) -> NDArray[np.float64]:
    """(E, len(targets)) privileged quantities of each episode from its outcome record, in
    the units of :data:`TARGET_SETS` (default: the key-insertion in-hand pose u, v [mm], yaw
    [deg]); a clear error for episodes without them (real or converted data)."""
    keys = list(TARGETS if targets is None else targets)
    rows = []
    for path in paths:
        outcome = _outcome(path)
        missing = [k for k in keys if k not in outcome]
        if missing:
            raise DataError(
                f"no privileged {', '.join(missing)} in the mitas.outcome record",
                path=path,
                hint="needs episodes recorded in the simulated rig (`mitas record --rig sim`), "
                "which log the in-hand pose; real and converted episodes do not have it",
            )
        try:
            rows.append([float(outcome[k]) for k in keys])
        except ValueError as err:
            raise DataError(f"unreadable in-hand pose in mitas.outcome: {err}", path=path) from err
    return np.asarray(rows, np.float64).reshape(len(paths), len(keys))
