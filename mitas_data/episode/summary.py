"""One-look summaries of episode files, for ``mitas info``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .reader import EpisodeReader


@dataclass(frozen=True, slots=True)
class StreamSummary:
    """Per-stream figures: count, measured and declared rate (Hz), first/last log time (ns)."""

    name: str
    schema: str
    count: int
    rate_hz: float
    declared_rate_hz: float
    first_ns: int
    last_ns: int


@dataclass(frozen=True, slots=True)
class EpisodeSummary:
    """What ``mitas info`` shows about one file."""

    path: Path
    size_bytes: int
    format_version: str
    task: str
    episode_index: int
    success: bool | None
    duration_s: float
    streams: list[StreamSummary]
    metadata: dict[str, dict[str, str]]
    attachments: list[str]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (times as int ns, rates in Hz)."""
        return {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "format_version": self.format_version,
            "task": self.task,
            "episode_index": self.episode_index,
            "success": self.success,
            "duration_s": self.duration_s,
            "streams": {
                s.name: {
                    "schema": s.schema,
                    "count": s.count,
                    "rate_hz": s.rate_hz,
                    "declared_rate_hz": s.declared_rate_hz,
                    "first_ns": s.first_ns,
                    "last_ns": s.last_ns,
                }
                for s in self.streams
            },
            "metadata": self.metadata,
            "attachments": self.attachments,
        }


def summarize_episode(path: str | Path) -> EpisodeSummary:
    """Summarise one episode from its index and metadata (no message is decoded)."""
    path = Path(path)
    with EpisodeReader(path) as ep:
        streams = [
            StreamSummary(
                name=s.name,
                schema=s.schema,
                count=s.count,
                rate_hz=s.rate_hz,
                declared_rate_hz=ep.sensors[s.name].rate_hz if s.name in ep.sensors else 0.0,
                first_ns=s.first_ns,
                last_ns=s.last_ns,
            )
            for s in ep.streams.values()
        ]
        attachments = ep.attachment_names()
        return EpisodeSummary(
            path=path,
            size_bytes=path.stat().st_size,
            format_version=ep.records["mitas.episode"]["format_version"],
            task=ep.info.task,
            episode_index=ep.info.episode_index,
            success=ep.success,
            duration_s=(ep.end_ns - ep.start_ns) / 1e9,
            streams=streams,
            metadata=ep.records,
            attachments=attachments,
        )
