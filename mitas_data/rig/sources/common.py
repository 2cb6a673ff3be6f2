"""Helpers shared by the sources: per-stream strictly increasing stamps, pacing, image infos."""

from __future__ import annotations

import time

from ..base import Sample

#: ``read`` blocks at most this long, s, so a stopping recorder never waits on a source.
MAX_BLOCK_S = 0.05


class Stamper:
    """Makes log and publish times strictly increase within each stream (two samples received
    in the same nanosecond get 1 ns apart), as the format requires."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, int]] = {}

    def sample(self, stream: str, log_ns: int, publish_ns: int, payload: object) -> Sample:
        last_log, last_pub = self._last.get(stream, (-1, -1))
        log = max(int(log_ns), last_log + 1)
        pub = max(int(publish_ns), last_pub + 1)
        self._last[stream] = (log, pub)
        return Sample(stream, log, pub, payload)


def sleep_until(deadline_monotonic_ns: int) -> None:
    """Sleep until the monotonic clock reaches the deadline, at most :data:`MAX_BLOCK_S`."""
    wait = (deadline_monotonic_ns - time.monotonic_ns()) / 1e9
    if wait > 0:
        time.sleep(min(wait, MAX_BLOCK_S))
