"""Model inputs cut from live sensor samples, exactly as
:class:`~mitas_data.data.dataset.WindowDataset` cuts them from a recorded episode (same kernels,
same policies): what a closed-loop policy sees.

    buf = ObservationBuffer(window_config, sensors, event_hw=(120, 160))
    buf.add(step_result.samples)          # {stream: [(t_ns, payload), ...]}
    obs = buf.observation(t_ns)           # {sensor: float32 array}, no batch axis
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mitas_data.data.windows import WindowConfig
from mitas_data.episode.spec import EVENT_DTYPE
from mitas_data.errors import DataError, MissingStreamError
from mitas_data.functional import (
    event_frames_to_signed,
    latest_at_or_before,
    resize_frames,
    sample_times,
    split_events,
    stack_events,
    stack_unit,
)

#: How long samples are kept, ns (far more than a window with its history needs).
KEEP_NS = 2_000_000_000


class ObservationBuffer:
    """Recent samples of the streams a policy reads, and the observation at any recent time.

    Args:
        config: the window parameters the policy was trained with.
        sensors: sensor keys the policy reads (``wrist``, ``gelsight``, ``evetac``).
        event_hw: the Evetac sensor's (height, width), needed for raw events.
    """

    def __init__(
        self, config: WindowConfig, sensors: Sequence[str], *, event_hw: tuple[int, int] | None
    ) -> None:
        self.config = config
        self.sensors = tuple(sensors)
        self.event_hw = event_hw
        streams = [config.stream_of(s) for s in self.sensors]
        self._frames: dict[str, deque[tuple[int, NDArray[np.uint8]]]] = {
            s: deque() for s in streams if s != "evetac"
        }
        self._first: dict[str, tuple[int, NDArray[np.uint8]]] = {}
        self._events: deque[NDArray[Any]] = deque()
        self._actions: list[int] = []

    def add(self, samples: Mapping[str, Sequence[tuple[int, Any]]]) -> None:
        """Take one step's samples (streams the policy does not read are ignored)."""
        for stream, items in self._frames.items():
            for t, img in samples.get(stream, ()):
                small = resize_frames(
                    np.asarray(img)[None], self.config.out_hw(self._sensor(stream))
                )[0]
                if stream not in self._first:
                    self._first[stream] = (int(t), small)
                items.append((int(t), small))
        if "evetac" in self.sensors and self.config.evetac_source == "events":
            for _, ev in samples.get("evetac", ()):
                if len(ev):
                    self._events.append(ev)
        self._actions.extend(int(t) for t, _ in samples.get("action", ()))
        self._trim()

    def _sensor(self, stream: str) -> str:
        return "evetac" if stream == "evetac_frames" else stream

    def _trim(self) -> None:
        newest = max((q[-1][0] for q in self._frames.values() if q), default=None)
        if newest is None and self._events:
            newest = int(self._events[-1]["t"][-1])
        if newest is None:
            return
        horizon = newest - KEEP_NS
        for q in self._frames.values():
            while len(q) > 1 and q[1][0] <= horizon:
                q.popleft()
        while self._events and int(self._events[0]["t"][-1]) < horizon:
            self._events.popleft()

    def ready(self) -> bool:
        """Whether every image stream read has delivered a frame (a policy waits until then)."""
        return all(self._frames.values())

    def observation(self, t_ns: int) -> dict[str, NDArray[np.float32]]:
        """The model input for a decision at ``t_ns`` (the stamp of the action to be issued)."""
        cfg = self.config
        hist = [*self._actions[-(cfg.n_obs - 1) :], int(t_ns)] if cfg.n_obs > 1 else [int(t_ns)]
        first = self._actions[0] if self._actions else int(t_ns)
        times = np.array([first] * (cfg.n_obs - len(hist)) + hist, np.int64)
        out: dict[str, NDArray[np.float32]] = {}
        for s in self.sensors:
            stream = cfg.stream_of(s)
            if stream == "evetac":
                arr = self._event_window(times)
            else:
                arr = self._frame_window(s, stream, times)
            out[s] = arr[0] if cfg.n_obs == 1 else arr
        return out

    def _frame_window(
        self, sensor: str, stream: str, times: NDArray[np.int64]
    ) -> NDArray[np.float32]:
        cfg = self.config
        q = self._frames[stream]
        if not q:
            raise MissingStreamError("no frame received yet", stream=stream)
        items = list(q)
        if items[0][0] != self._first[stream][0]:
            items.insert(0, self._first[stream])  # "repeat" before the first frame
        ft = np.array([t for t, _ in items], np.int64)
        n = cfg.n_frames(sensor)
        idx = latest_at_or_before(ft, sample_times(times, window_ns=cfg.window_ns, n=n))
        rows = [np.stack([items[int(i)][1] for i in row]) for row in idx]
        if stream == "evetac_frames":
            return np.stack([event_frames_to_signed(r) for r in rows])[:, None]
        return np.stack([stack_unit(r) for r in rows])

    def _event_window(self, times: NDArray[np.int64]) -> NDArray[np.float32]:
        cfg = self.config
        if self.event_hw is None:
            raise DataError("raw events need the Evetac sensor size (event_hw)", stream="evetac")
        ev = np.concatenate(list(self._events)) if self._events else np.zeros(0, EVENT_DTYPE)
        starts = times - cfg.window_ns
        ev = ev[(ev["t"] >= starts.min()) & (ev["t"] < times.max())]
        frames = stack_events(
            *split_events(ev),
            starts_ns=starts,
            window_ns=cfg.window_ns,
            n_bins=cfg.evetac_frames,
            sensor_hw=self.event_hw,
            out_hw=cfg.evetac_hw,
            scale=cfg.event_scale,
        )
        return frames[:, None]
