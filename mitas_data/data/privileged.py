"""The privileged per-episode quantities that the sim records and a real rig cannot.

Episodes recorded in the simulated rig end with a ``mitas.outcome`` record that holds the
grasp GelSight must reveal: the in-hand pose of the key (``key_insertion``) or of the eraser
(``wiping``), :data:`TARGET_SETS`. ``mitas probe`` regresses them from a policy's features; a
training run may read them out as an auxiliary loss (``ModelConfig.grasp_targets``, reported
apart from plain behaviour cloning). Real and converted episodes do not have them: asking for
them there is a :class:`~mitas_data.errors.DataError` naming what is missing.

Episodes recorded since the contact trace was added also hold a per-step quantity: the contact
force on the held object at each ``/ee_pose`` sample (:data:`CONTACT_TARGET`,
:func:`contact_forces`, :func:`contact_traces`), which ``mitas probe`` reads per window when
every episode has it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode import EpisodeReader
from mitas_data.episode.spec import CONTACT_FORCE_KEY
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
#: The per-window privileged quantity and its unit: the contact force at the window's time.
CONTACT_TARGET: dict[str, str] = {CONTACT_FORCE_KEY: "N"}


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


def contact_forces(path: Path) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """(times ns, contact force N) at each ``/ee_pose`` sample of a sim episode, from its
    outcome record's ``contact_force_n``; a clear error when the trace is missing or does not
    match the poses."""
    trace = _read_trace(path)
    if trace is None:
        raise DataError(
            f"no privileged {CONTACT_FORCE_KEY} in the mitas.outcome record",
            path=path,
            hint="needs episodes recorded in the simulated rig by this version, which log "
            "the contact force at each pose; real and converted episodes do not have it",
        )
    return trace


def contact_traces(
    paths: Sequence[Path],
) -> dict[Path, tuple[NDArray[np.int64], NDArray[np.float64]]] | None:
    """Every episode's contact trace (:func:`contact_forces`), each file read once; None when
    any episode lacks it (real, converted or older sim episodes)."""
    out = {}
    for p in paths:
        trace = _read_trace(p)
        if trace is None:
            return None
        out[p] = trace
    return out or None


def _read_trace(path: Path) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
    """The episode's contact trace; None when its outcome record has none."""
    with EpisodeReader(path) as ep:
        text = dict(ep.outcome or {}).get(CONTACT_FORCE_KEY)
        if text is None:
            return None
        times = ep.read_poses().times
    try:
        forces = np.array([float(v) for v in text.split(",")], np.float64)
    except ValueError as err:
        msg = f"unreadable {CONTACT_FORCE_KEY} in mitas.outcome: {err}"
        raise DataError(msg, path=path) from err
    if len(forces) != len(times):
        raise DataError(
            f"{CONTACT_FORCE_KEY} holds {len(forces)} values for {len(times)} poses",
            path=path,
            stream="ee_pose",
        )
    return np.asarray(times, np.int64), forces


def force_at(
    trace: tuple[NDArray[np.int64], NDArray[np.float64]], time_ns: NDArray[np.int64]
) -> NDArray[np.float64]:
    """The traced contact force (N) at each of ``time_ns``: the value of the last pose at or
    before it (0 before the first)."""
    times, forces = trace
    i = np.searchsorted(times, np.asarray(time_ns, np.int64), side="right") - 1
    return np.where(i >= 0, forces[np.clip(i, 0, None)], 0.0)
