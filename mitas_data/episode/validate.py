"""Check that files are valid mitas episodes, reporting every problem with file, stream and time.

Checks, in order: the file opens as a mitas episode of a known format version; the metadata
records are complete; the required streams are present; per stream, log and publish times are
strictly increasing in file order, every message decodes and agrees with the declared sensor
(image size, event coordinates); the measured rate is within tolerance of the declared rate; no
gap between messages exceeds the threshold; the streams overlap in time.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from ..errors import MitasError, format_time_ns
from . import codec
from .reader import EpisodeReader
from .spec import (
    EPISODE_RECORD,
    EVENT_STREAMS,
    REQUIRED_STREAMS,
    SENSORS_RECORD,
    STREAMS,
    TOPIC_TO_STREAM,
)
from .writer import PARTIAL_SUFFIX


@dataclass(frozen=True, slots=True)
class Problem:
    """One reason a file is not a valid episode. ``time_s`` is seconds after the episode start."""

    path: Path
    message: str
    stream: str | None = None
    time_s: float | None = None

    def render(self) -> str:
        where = [str(self.path)]
        if self.stream:
            where.append(f"stream {self.stream}")
        if self.time_s is not None:
            where.append(f"at {self.time_s:.3f} s")
        return f"{', '.join(where)}: {self.message}"


@dataclass(frozen=True, slots=True)
class ValidationOptions:
    """Tolerances of :func:`validate_episode`.

    Attributes:
        rate_tolerance: allowed relative deviation of a stream's measured rate from its declared
            rate (0.2 = ±20 %).
        gap_periods: a gap longer than this many declared periods is a problem ...
        min_gap_s: ... unless it is shorter than this, s.
        min_overlap: the time span shared by all required streams, as a fraction of the episode's
            span, must be at least this.
        decode: decode every message (slower, thorough).
    """

    rate_tolerance: float = 0.2
    gap_periods: float = 5.0
    min_gap_s: float = 0.1
    min_overlap: float = 0.5
    decode: bool = True


def episode_files(paths: Iterable[str | Path]) -> list[Path]:
    """Expand files and folders (recursively) into episode files, sorted per argument.

    Unfinished ``.mcap.partial`` files are included so that they are reported, not missed.
    """
    out: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            found = [*path.rglob("*.mcap"), *path.rglob(f"*.mcap{PARTIAL_SUFFIX}")]
            out.extend(sorted(found))
        else:
            out.append(path)
    return out


def validate_episode(
    path: str | Path, *, options: ValidationOptions | None = None
) -> list[Problem]:
    """All problems of one file; an empty list means it is a valid mitas episode."""
    opts = options or ValidationOptions()
    path = Path(path)
    if path.name.endswith(PARTIAL_SUFFIX):
        return [Problem(path, "unfinished recording (.partial); salvage it with `mitas recover`")]
    try:
        reader = EpisodeReader(path)
    except MitasError as err:
        hint = f" ({err.hint})" if err.hint else ""
        return [Problem(path, err.message + hint, err.stream)]
    with reader:
        return _Validator(reader, opts).run()


class _Validator:
    def __init__(self, reader: EpisodeReader, opts: ValidationOptions) -> None:
        self.reader = reader
        self.opts = opts
        self.path = reader.path
        self.problems: list[Problem] = []
        self.publish: dict[str, list[int]] = {}  # publish times per stream, when decoding
        self.t0 = reader.start_ns

    def add(self, message: str, stream: str | None = None, time_ns: int | None = None) -> None:
        rel = None if time_ns is None else (time_ns - self.t0) / 1e9
        self.problems.append(Problem(self.path, message, stream, rel))

    def run(self) -> list[Problem]:
        self.check_metadata()
        self.check_presence()
        if self.opts.decode:
            self.check_messages()
        self.check_rates_and_gaps()
        self.check_overlap()
        return self.problems

    def declared_rate(self, stream: str) -> float:
        info = self.reader.sensors.get(stream)
        return info.rate_hz if info else 0.0

    def check_metadata(self) -> None:
        if SENSORS_RECORD not in self.reader.records:
            self.add(f"no {SENSORS_RECORD} metadata record")
        for stream in self.reader.streams:
            info = self.reader.sensors.get(stream)
            if info is None:
                self.add(f"{SENSORS_RECORD} does not describe this stream", stream)
                continue
            if not info.rate_hz > 0:
                self.add(f"{SENSORS_RECORD}: {stream}.rate_hz must be > 0", stream)
            if STREAMS[stream].kind in ("image", "events") and not (
                info.width > 0 and info.height > 0
            ):
                self.add(f"{SENSORS_RECORD}: {stream}.width and .height must be > 0", stream)
        if not self.reader.info.task:
            self.add(f"{EPISODE_RECORD}: task is empty")

    def check_presence(self) -> None:
        streams = self.reader.streams
        for name in REQUIRED_STREAMS:
            if name not in streams or streams[name].count == 0:
                self.add("required stream is missing or empty", name)
        if not any(streams.get(n) is not None and streams[n].count for n in EVENT_STREAMS):
            self.add(f"no Evetac stream: need one of {', '.join(EVENT_STREAMS)}")

    def check_messages(self) -> None:
        last_log: dict[str, int] = {}
        last_pub: dict[str, int] = {}
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            with open(self.path, "rb") as f:
                for record in StreamReader(f, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        self.check_message(record, schemas, channels, last_log, last_pub)
        except (McapError, struct.error, ValueError, EOFError) as err:
            self.add(f"corrupt data section: {err}")

    def check_message(
        self,
        msg: Message,
        schemas: dict[int, Schema],
        channels: dict[int, Channel],
        last_log: dict[str, int],
        last_pub: dict[str, int],
    ) -> None:
        channel = channels.get(msg.channel_id)
        if channel is None:
            self.add(f"message on unknown channel {msg.channel_id}", None, msg.log_time)
            return
        stream = channel.metadata.get("mitas.stream") or TOPIC_TO_STREAM.get(channel.topic)
        if stream not in STREAMS:
            return  # foreign channels are allowed and ignored
        self.publish.setdefault(stream, []).append(msg.publish_time)
        schema = schemas.get(channel.schema_id)
        if schema is None or schema.name != STREAMS[stream].schema:
            got = schema.name if schema else "none"
            if last_log.get(stream) is None:
                self.add(f"schema is {got}, expected {STREAMS[stream].schema}", stream)
            last_log[stream] = msg.log_time
            return
        for last, t, what in (
            (last_log, msg.log_time, "log"),
            (last_pub, msg.publish_time, "publish"),
        ):
            prev = last.get(stream)
            if prev is not None and t <= prev:
                self.add(
                    f"{what} time goes back or repeats ({format_time_ns(t - prev)})", stream, t
                )
            last[stream] = t
        try:
            stamp, content = codec.decode_any(schema.name, msg.data)
            self.check_content(stream, schema.name, content, msg.log_time)
        except MitasError as err:
            self.add(f"cannot decode message: {err.message}", stream, msg.log_time)
            return
        if stamp != msg.publish_time:
            self.add("message stamp differs from its publish time", stream, msg.log_time)

    def check_content(
        self, stream: str, schema: str, content: np.ndarray | None, log_time: int
    ) -> None:
        """Decoded ``content`` (an image or an events array) agrees with the declared sensor."""
        info = self.reader.sensors.get(stream)
        if info is None or content is None:
            return
        if schema in ("foxglove.CompressedImage", "foxglove.RawImage"):
            image = content
            if image.shape[:2] != (info.height, info.width):
                got = f"{image.shape[1]}x{image.shape[0]}"
                self.add(f"frame is {got}, declared {info.width}x{info.height}", stream, log_time)
        elif schema == "foxglove.PointCloud":
            events = content
            if len(events) and (
                events["x"].max() >= info.width
                or events["y"].max() >= info.height
                or events["p"].max() > 1
                or np.any(np.diff(events["t"]) < 0)
            ):
                self.add("events outside the sensor, bad polarity or unsorted", stream, log_time)

    def check_rates_and_gaps(self) -> None:
        for name, stream in self.reader.streams.items():
            declared = self.declared_rate(name)
            if stream.count < 2 or declared <= 0:
                continue
            measured = stream.rate_hz
            if abs(measured / declared - 1.0) > self.opts.rate_tolerance:
                self.add(
                    f"rate {measured:.2f} Hz is not within {self.opts.rate_tolerance:.0%} of the "
                    f"declared {declared:g} Hz",
                    name,
                )
            # Gaps in the data are judged on publish (sensor) times when the messages were read:
            # a recorder that stalls but loses nothing delivers late, not less.
            pub = self.publish.get(name, [])
            times = np.asarray(pub, np.int64) if len(pub) == stream.count else stream.log_times
            gaps = np.diff(times)
            limit_ns = max(self.opts.min_gap_s, self.opts.gap_periods / declared) * 1e9
            worst = int(np.argmax(gaps))
            if gaps[worst] > limit_ns:
                n_gaps = int(np.count_nonzero(gaps > limit_ns))
                self.add(
                    f"gap of {gaps[worst] / 1e9:.3f} s (limit {limit_ns / 1e9:.3f} s; "
                    f"{n_gaps} gap(s) in all)",
                    name,
                    int(stream.log_times[worst]),
                )

    def check_overlap(self) -> None:
        spans = {
            n: (s.first_ns, s.last_ns)
            for n, s in self.reader.streams.items()
            if s.count and (n in REQUIRED_STREAMS or n in EVENT_STREAMS)
        }
        if len(spans) < 2:
            return
        lo = max(a for a, _ in spans.values())
        hi = min(b for _, b in spans.values())
        union = max(b for _, b in spans.values()) - min(a for a, _ in spans.values())
        if union <= 0:
            return
        shared = max(0, hi - lo) / union
        if shared < self.opts.min_overlap:
            late = max(spans, key=lambda n: spans[n][0])
            early = min(spans, key=lambda n: spans[n][1])
            self.add(
                f"streams share only {shared:.0%} of the episode's span (need "
                f"{self.opts.min_overlap:.0%}); {late} starts last, {early} ends first",
                late,
                spans[late][0],
            )
