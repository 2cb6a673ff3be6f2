"""Which episode a bag message belongs to: one per bag, or split by a marker topic or time gaps.

:class:`SegmentTracker` is fed the bag's messages in bag order (markers and the mapped streams'
messages) and answers with an episode number or None (between episodes). It keeps O(1) state,
and both passes over a bag feed it the same sequence, so they agree message by message.

Markers: ``std_msgs/Empty`` or ``Bool`` true starts an episode (ending the one open), ``Bool``
false ends it; with a marker topic, messages before the first start belong to no episode. Gaps:
a new episode starts where no mapped message arrived for longer than the gap.
"""

from __future__ import annotations

from pathlib import Path

from mitas_data.errors import ConfigError


class SegmentTracker:
    """Assigns messages, in bag order, to episodes ``0, 1, ...``.

    Args:
        by_marker: episodes are opened and closed by :meth:`marker` calls.
        gap_ns: also start a new episode after a pause longer than this, ns (None: never).
    """

    def __init__(self, *, by_marker: bool = False, gap_ns: int | None = None) -> None:
        if gap_ns is not None and gap_ns <= 0:
            raise ConfigError(f"split gap must be > 0 s, got {gap_ns / 1e9}", field="--split-gap")
        self.gap_ns = gap_ns
        self.current: int | None = None if by_marker else 0
        self.opened = 0 if by_marker else 1
        self._prev: int | None = None

    def marker(self, start: bool) -> None:
        """A marker message: ``start`` opens a new episode, otherwise the open one ends."""
        if start:
            self.current = self.opened
            self.opened += 1
        else:
            self.current = None
        self._prev = None  # a pause before a marker splits nothing

    def message(self, t_ns: int) -> int | None:
        """A mapped stream's message at log time ``t_ns``: its episode, or None."""
        t = int(t_ns)
        if (
            self.gap_ns is not None
            and self._prev is not None
            and self.current is not None
            and t - self._prev > self.gap_ns
        ):
            self.current = self.opened
            self.opened += 1
        self._prev = t
        return self.current


def is_episode_target(out: Path) -> bool:
    """Whether an output path names one episode file (``*.mcap``, not an existing folder)
    rather than a folder for episodes."""
    return out.suffix == ".mcap" and not out.is_dir()


def episode_paths(out: Path, count: int, *, split: bool) -> list[Path]:
    """Output files: ``out`` itself, or ``run3_000.mcap, run3_001.mcap, ...`` when splitting."""
    if not split:
        return [out]
    return [out.with_name(f"{out.stem}_{i:03d}{out.suffix}") for i in range(count)]
