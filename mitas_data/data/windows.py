"""Training windows: what the model sees at each control step, cut out of one episode.

For each observation time ``t`` (the publish time of each ``action`` message, i.e. the control
rate) the window is ``[t − L, t]`` with ``L = WindowConfig.window_ns`` (60 ms):

* ``wrist``: ``wrist_frames`` frames at uniform sample times over the closed window (both ends,
  see :mod:`mitas_data.functional.frames`), latest frame at or before each, resized to
  ``wrist_hw``, stacked on channels → float32 ``[3·n, H, W]`` in ``[0, 1]``.
* ``gelsight``: the same → ``[3·n, 120, 160]``.
* ``evetac``: float32 ``[1, n, 120, 160]`` in ``[−½, ½]``, 0 = no event. Default source
  ``"events"``: raw events in ``n`` fixed bins over ``[t − L, t)`` (3.75 ms each), see
  :mod:`mitas_data.functional.events`; source ``"frames"``: ``n`` uniform samples of the
  ``evetac_frames`` stream, ``(v − 127)/255``.
* ``action``: ``horizon`` actions from the one at ``t`` on, min-max normalised to ``[−1, 1]``
  with the dataset statistics (raw deltas when no statistics are given); ``action_mask``
  (bool, ``True`` = real action) marks padding past the episode end (padding = zero delta).

Episode-start policy (``start_policy``): ``"repeat"`` (default) keeps every control step; a
sample time before a stream's first frame takes that first frame, event bins before the first
event packet are empty (0), and history steps before the first action repeat the first
observation. ``"drop"`` keeps only the steps whose whole history lies inside every selected
stream. With ``n_obs > 1`` each sensor key gets a leading history axis ``[n_obs, ...]`` (oldest
first); with ``n_obs = 1`` it has none. The MiTaS models and ``mitas train`` take one step
(``TrainConfig`` refuses ``n_obs > 1``); the history axis is for models of your own.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode.reader import EpisodeReader
from mitas_data.errors import ConfigError, DataError, MissingStreamError
from mitas_data.functional import (
    DEFAULT_EVENT_SCALE,
    action_chunks,
    event_frames_to_signed,
    latest_at_or_before,
    minmax_normalize,
    resize_frames,
    sample_times,
    split_events,
    stack_events,
    stack_unit,
)
from mitas_data.sensors import SENSORS

ARRAY_KEYS: tuple[str, ...] = (*SENSORS, "action", "action_mask")

EvetacSource = Literal["events", "frames"]
StartPolicy = Literal["repeat", "drop"]


@dataclass(frozen=True, kw_only=True, slots=True)
class WindowConfig:
    """Every windowing parameter; recorded (``to_dict``) with whatever is built from it."""

    window_ns: int = 60_000_000  # observation window [t − L, t], ns (paper: 0.06 s)
    wrist_frames: int = 2  # wrist RGB frames per window, stacked on channels
    wrist_hw: tuple[int, int] = (128, 128)  # wrist output (height, width), px
    gelsight_frames: int = 2  # GelSight RGB frames per window
    gelsight_hw: tuple[int, int] = (120, 160)  # GelSight output (height, width), px
    evetac_frames: int = 16  # Evetac frames per window (event bins of L/16 = 3.75 ms)
    evetac_hw: tuple[int, int] = (120, 160)  # Evetac output (height, width), px
    evetac_source: EvetacSource = "events"  # "events": raw events binned; "frames": evetac_frames
    event_scale: float = DEFAULT_EVENT_SCALE  # value of one event (15/255 = one Evetac grey step)
    horizon: int = 16  # action chunk length H
    n_obs: int = 1  # observation history (control steps per sample); > 1 adds a leading axis
    start_policy: StartPolicy = "repeat"  # episode start: "repeat" first frame, or "drop" steps

    def __post_init__(self) -> None:
        for name in ("wrist_frames", "gelsight_frames", "evetac_frames", "horizon", "n_obs"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=name)
        if int(self.window_ns) < int(self.evetac_frames):
            raise ConfigError(
                f"must be >= evetac_frames ns, got {self.window_ns}", field="window_ns"
            )
        for name in ("wrist_hw", "gelsight_hw", "evetac_hw"):
            hw = getattr(self, name)
            if len(hw) != 2 or min(int(v) for v in hw) < 1:
                raise ConfigError(f"must be two positive sizes, got {hw}", field=name)
            object.__setattr__(self, name, (int(hw[0]), int(hw[1])))
        if self.evetac_source not in ("events", "frames"):
            raise ConfigError(
                f"must be 'events' or 'frames', got {self.evetac_source!r}", field="evetac_source"
            )
        if self.start_policy not in ("repeat", "drop"):
            raise ConfigError(
                f"must be 'repeat' or 'drop', got {self.start_policy!r}", field="start_policy"
            )
        if not (float(self.event_scale) > 0.0):
            raise ConfigError(f"must be > 0, got {self.event_scale}", field="event_scale")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> WindowConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown window parameter(s) {', '.join(unknown)}")
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)

    def fingerprint(self) -> str:
        """Short hash of the parameters (cache keys)."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def stream_of(self, sensor: str) -> str:
        """Episode stream a sensor key is read from."""
        if sensor == "evetac":
            return "evetac" if self.evetac_source == "events" else "evetac_frames"
        return sensor

    def n_frames(self, sensor: str) -> int:
        return {"wrist": self.wrist_frames, "gelsight": self.gelsight_frames}.get(
            sensor, self.evetac_frames
        )

    def out_hw(self, sensor: str) -> tuple[int, int]:
        return {"wrist": self.wrist_hw, "gelsight": self.gelsight_hw}.get(sensor, self.evetac_hw)

    def shapes(self, sensors: Sequence[str]) -> dict[str, tuple[int, ...]]:
        """Shape of each array key of one sample (no batch axis)."""
        hist = (self.n_obs,) if self.n_obs > 1 else ()
        out: dict[str, tuple[int, ...]] = {}
        for s in sensors:
            h, w = self.out_hw(s)
            n = self.n_frames(s)
            out[s] = (*hist, 1, n, h, w) if s == "evetac" else (*hist, 3 * n, h, w)
        out["action"] = (self.horizon, 4)
        out["action_mask"] = (self.horizon,)
        return out


@dataclass(frozen=True, slots=True)
class EpisodeIndex:
    """Timing of one episode needed to cut its windows (no pixel is decoded to build it).

    Attributes:
        path: the episode file.
        obs_ns: observation times, int64 ``[N]`` (action publish times kept by the policy).
        obs_action: index of each observation's action, int64 ``[N]``.
        history: action-row of each history step, int64 ``[N, n_obs]`` (oldest first).
        action_ns, actions: the whole action stream, ``[M]`` ns and float32 ``[M, 4]``.
        frame_ns: per image stream, frame publish times int64 ``[F]``.
        frame_log_ns: per image stream, frame log times int64 ``[F]`` (to read by range).
        sample_idx: per image sensor, frame index per history step and sample,
            int64 ``[N, n_obs, n_frames]``.
        event_hw: Evetac sensor (height, width) when events are used, else None.
        first_event_ns: first event packet's publish time when events are used, else None.
    """

    path: Path
    obs_ns: NDArray[np.int64]
    obs_action: NDArray[np.int64]
    history: NDArray[np.int64]
    action_ns: NDArray[np.int64]
    actions: NDArray[np.float32]
    frame_ns: dict[str, NDArray[np.int64]]
    frame_log_ns: dict[str, NDArray[np.int64]]
    sample_idx: dict[str, NDArray[np.int64]]
    event_hw: tuple[int, int] | None
    first_event_ns: int | None

    def __len__(self) -> int:
        return int(self.obs_ns.shape[0])


def require_streams(reader: EpisodeReader, config: WindowConfig, sensors: Sequence[str]) -> None:
    """Raise :class:`MissingStreamError` naming file and stream if a needed stream is absent."""
    for stream in ("action", *(config.stream_of(s) for s in sensors)):
        if not reader.has(stream) or reader.streams[stream].count == 0:
            other = {"evetac": "frames", "evetac_frames": "events"}.get(stream)
            hint = f"or choose evetac_source={other!r}" if other else None
            raise MissingStreamError(
                "stream needed for windows is absent or empty",
                path=reader.path,
                stream=stream,
                hint=("drop this sensor from the subset " + (hint or "")).strip(),
            )


def check_frame_times(times: NDArray[np.int64], *, path: Path, stream: str) -> None:
    """Refuse a stream whose sorted frame publish times repeat: which frame a window samples
    would be ambiguous. Raises :class:`DataError` naming file, stream and time."""
    same = np.flatnonzero(np.diff(times) == 0)
    if len(same):
        t = int(times[same[0]])
        raise DataError(
            f"frames share a publish time ({len(same)} repeated, the first at {t} ns)",
            path=path,
            stream=stream,
            time_ns=t,
            hint="run mitas validate on the file; each frame needs its own sensor time",
        )


def first_event_time(reader: EpisodeReader) -> int:
    """Publish (sensor) time of the first Evetac packet, ns: the clock of the observation times
    (action publish times), whatever the packets' log (receive) lag."""
    for msg in reader.iter_messages("evetac"):
        return int(msg.publish_time)
    raise MissingStreamError("no Evetac packet", path=reader.path, stream="evetac")


def plan_windows(
    action_ns: NDArray[np.int64],
    frame_ns: Mapping[str, NDArray[np.int64]],
    first_event_ns: int | None,
    config: WindowConfig,
) -> tuple[NDArray[np.int64], NDArray[np.int64], dict[str, NDArray[np.int64]]]:
    """Which control steps become observations, and which frames each samples (pure).

    Args:
        action_ns: action publish times, int64 ``[M]`` (the observation clock).
        frame_ns: per image sensor key, its stream's frame times (sorted), int64 ``[F]``.
        first_event_ns: first Evetac packet time when raw events are used, else None.
        config: window parameters (``start_policy``, ``n_obs``, ``window_ns``, frames).

    Returns:
        ``(obs_action [N], history [N, n_obs], sample_idx {sensor: [N, n_obs, n_frames]})``.
    """
    m = action_ns.shape[0]
    rows = np.arange(m, dtype=np.int64)
    lag = np.arange(config.n_obs - 1, -1, -1, dtype=np.int64)
    keep = np.ones(m, dtype=bool)
    if config.start_policy == "drop":
        keep &= rows >= config.n_obs - 1
        earliest = action_ns[np.maximum(rows - config.n_obs + 1, 0)] - config.window_ns
        for t in frame_ns.values():
            keep &= earliest >= t[0]
        if first_event_ns is not None:
            keep &= earliest >= first_event_ns
    obs_action = rows[keep]
    history = np.maximum(obs_action[:, None] - lag[None, :], 0)
    sample_idx: dict[str, NDArray[np.int64]] = {}
    for s, t in frame_ns.items():
        n = config.n_frames(s)
        st = sample_times(action_ns[history.reshape(-1)], window_ns=config.window_ns, n=n)
        idx = latest_at_or_before(t, st, before_first="repeat")
        sample_idx[s] = idx.reshape(len(obs_action), config.n_obs, n)
    return obs_action, history, sample_idx


def index_episode(
    reader: EpisodeReader, config: WindowConfig, sensors: Sequence[str]
) -> EpisodeIndex:
    """Observation times and frame choices of one episode (reads timestamps only)."""
    require_streams(reader, config, sensors)
    acts = reader.read_actions()
    action_ns = np.asarray(acts.times, np.int64)
    actions = np.asarray(acts.delta, np.float32)
    frame_ns: dict[str, NDArray[np.int64]] = {}
    frame_log: dict[str, NDArray[np.int64]] = {}
    for s in sensors:
        stream = config.stream_of(s)
        if stream == "evetac":
            continue
        pub, log = [], []
        for msg in reader.iter_messages(stream):  # times only: no payload copies
            pub.append(msg.publish_time)
            log.append(msg.log_time)
        order = np.argsort(np.asarray(pub, np.int64), kind="stable")
        frame_ns[stream] = np.asarray(pub, np.int64)[order]
        frame_log[stream] = np.asarray(log, np.int64)[order]
        check_frame_times(frame_ns[stream], path=reader.path, stream=stream)
    event_hw: tuple[int, int] | None = None
    first_event: int | None = None
    if "evetac" in sensors and config.evetac_source == "events":
        info = reader.sensors.get("evetac")
        if info is None or info.width <= 0 or info.height <= 0:
            raise MissingStreamError(
                "evetac sensor resolution is not recorded", path=reader.path, stream="evetac"
            )
        event_hw = (int(info.height), int(info.width))
        first_event = first_event_time(reader)

    obs_action, history, sample_idx = plan_windows(
        action_ns,
        {s: frame_ns[config.stream_of(s)] for s in sensors if config.stream_of(s) in frame_ns},
        first_event,
        config,
    )
    return EpisodeIndex(
        path=reader.path,
        obs_ns=action_ns[obs_action],
        obs_action=obs_action,
        history=history,
        action_ns=action_ns,
        actions=actions,
        frame_ns=frame_ns,
        frame_log_ns=frame_log,
        sample_idx=sample_idx,
        event_hw=event_hw,
        first_event_ns=first_event,
    )


def action_targets(
    index: EpisodeIndex,
    rows: NDArray[np.int64],
    config: WindowConfig,
    *,
    action_min: NDArray[np.float32] | None = None,
    action_max: NDArray[np.float32] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Action chunks ``[K, H, 4]`` (normalised when min/max are given) and masks ``[K, H]``."""
    chunks, mask = action_chunks(
        index.actions, horizon=config.horizon, indices=index.obs_action[rows]
    )
    if action_min is not None and action_max is not None:
        chunks = minmax_normalize(chunks, action_min, action_max)
    return chunks, mask


def _read_frames(
    reader: EpisodeReader, index: EpisodeIndex, stream: str, wanted: NDArray[np.int64]
) -> dict[int, NDArray[np.uint8]]:
    """Decode the frames with the given indices (by their log-time range)."""
    uniq = np.unique(wanted)
    log = index.frame_log_ns[stream]
    pub = index.frame_ns[stream]
    want = {int(pub[i]): int(i) for i in uniq}
    out: dict[int, NDArray[np.uint8]] = {}
    lo, hi = int(log[uniq].min()), int(log[uniq].max()) + 1
    for t, frame in reader.iter_images(stream, start_ns=lo, end_ns=hi):
        i = want.get(int(t))
        if i is not None and i not in out:
            out[i] = frame
    return out


def cut_windows(
    reader: EpisodeReader,
    index: EpisodeIndex,
    config: WindowConfig,
    sensors: Sequence[str],
    rows: Sequence[int] | NDArray[np.int64],
    *,
    action_min: NDArray[np.float32] | None = None,
    action_max: NDArray[np.float32] | None = None,
) -> dict[str, NDArray[Any]]:
    """Windows of observation rows ``rows`` straight from the file, batched on axis 0.

    This is the reference path (and what :class:`~mitas_data.data.dataset.WindowDataset` caches);
    keys are the selected sensors, ``action``, ``action_mask`` and ``time_ns``.
    """
    r = np.asarray(rows, dtype=np.int64).reshape(-1)
    k, n_obs = r.shape[0], config.n_obs
    out: dict[str, NDArray[Any]] = {}
    for s in sensors:
        stream = config.stream_of(s)
        h, w = config.out_hw(s)
        if stream == "evetac":
            if index.event_hw is None:
                raise DataError("episode was indexed without events", path=index.path)
            steps = index.history[r].reshape(-1)
            starts = index.action_ns[steps] - config.window_ns
            ev = reader.read_events(
                start_ns=int(starts.min()), end_ns=int(starts.max()) + config.window_ns
            )
            frames = stack_events(
                *split_events(ev),
                starts_ns=starts,
                window_ns=config.window_ns,
                n_bins=config.evetac_frames,
                sensor_hw=index.event_hw,
                out_hw=(h, w),
                scale=config.event_scale,
            )
            arr = frames.reshape(k, n_obs, 1, config.evetac_frames, h, w)
        else:
            idx = index.sample_idx[s][r]  # [K, n_obs, n]
            decoded = _read_frames(reader, index, stream, idx.reshape(-1))
            small = {i: resize_frames(f[None], (h, w))[0] for i, f in decoded.items()}
            if stream == "evetac_frames":
                arr = np.stack(
                    [
                        event_frames_to_signed(np.stack([small[int(i)] for i in row]))
                        for row in idx.reshape(-1, idx.shape[-1])
                    ]
                )
                arr = arr.reshape(k, n_obs, 1, config.evetac_frames, h, w)
            else:
                arr = np.stack(
                    [
                        stack_unit(np.stack([small[int(i)] for i in row]))
                        for row in idx.reshape(-1, idx.shape[-1])
                    ]
                )
                arr = arr.reshape(k, n_obs, 3 * config.n_frames(s), h, w)
        out[s] = arr[:, 0] if n_obs == 1 else arr
    out["action"], out["action_mask"] = action_targets(
        index, r, config, action_min=action_min, action_max=action_max
    )
    out["time_ns"] = index.obs_ns[r]
    return out
