"""Check that files are valid mitas episodes, reporting every problem with file, stream and time.

Checks, in order:

1. Integrity (:mod:`.integrity`): the file opens as a mitas episode of a known format version,
   its footer and summary CRC hold, every chunk header agrees with its index entry, and the
   statistics' message counts equal the message indexes'. ``--quick`` adds the message-index
   structure of every uncompressed chunk and every attachment's CRC, and stops there.
2. Content (the default): the whole data section is read in file order, its CRC (the
   data-section CRC: it covers metadata and attachment records too) and every chunk's CRC
   checked; every message is compared with what the indexes return for it (time, sequence,
   payload), and so are the metadata records and attachments, so a file is accepted only if
   reading it gives exactly what was written. Per stream, log and publish times are strictly
   increasing, an event packet's log time lies within ±500 ms of its stamp, and every message
   decodes and agrees with the declared sensor (image size, event coordinates).
3. Timing: the metadata records are complete, the required streams are present, each measured
   rate is within tolerance of the declared one, no gap between messages exceeds the threshold,
   and the streams overlap in time.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from isal.isal_zlib import crc32
from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ..errors import MitasError, UsageError, format_time_ns
from . import codec
from .index import RawMessage
from .integrity import check_attachment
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

#: Streams whose log time must stay within ``codec.MAX_EVENT_LOG_LAG_NS`` of the stamp.
EVENT_LOG_BOUND = ("evetac",)


def _fingerprint(m: Message | RawMessage) -> tuple[int, int, int, int]:
    """(log time, publish time, sequence, CRC-32 of the payload) of one message."""
    return (m.log_time, m.publish_time, m.sequence, crc32(m.data))


def _channel_key(c: Channel) -> tuple[object, ...]:
    return (c.id, c.topic, c.schema_id, c.message_encoding, sorted(c.metadata.items()))


def _schema_key(s: Schema) -> tuple[object, ...]:
    return (s.id, s.name, s.encoding, bytes(s.data))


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
        decode: read and decode every message and compare it with the indexes (slower,
            thorough); False is ``--quick``: structure and CRCs of the indexes only.
    """

    rate_tolerance: float = 0.2
    gap_periods: float = 5.0
    min_gap_s: float = 0.1
    min_overlap: float = 0.5
    decode: bool = True


def episode_files(
    paths: Iterable[str | Path], *, required: bool = False, partial: bool = True
) -> list[Path]:
    """Expand files and folders (recursively) into episode files, sorted per argument.

    A path that does not exist is a :class:`UsageError` naming it. Unfinished
    ``.mcap.partial`` files in folders are included (so that they are reported, not missed)
    unless ``partial`` is false. With ``required``, finding none is a :func:`no_episode_files`
    error.
    """
    given = [Path(raw) for raw in paths]
    out: list[Path] = []
    for path in given:
        if path.is_dir():
            found = [*path.rglob("*.mcap")]
            if partial:
                found += path.rglob(f"*.mcap{PARTIAL_SUFFIX}")
            out.extend(sorted(p for p in found if p.is_file()))
        elif path.exists():
            out.append(path)
        else:
            raise UsageError("no such episode file or folder", path=path)
    if required and not out:
        raise no_episode_files(given)
    return out


def no_episode_files(paths: Iterable[Path]) -> UsageError:
    """The one error (and wording) of every command given folders without episodes."""
    return UsageError(
        f"no episode files (*.mcap) under {', '.join(map(str, paths)) or 'the given paths'}",
        hint="give episode files, or folders that hold them",
    )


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
        return [_refusal(path, err)]
    with reader:
        try:
            validator = _Validator(reader, opts)  # reads the streams' index (checked)
        except MitasError as err:
            return [_refusal(path, err)]
        return validator.run()


def _refusal(path: Path, err: MitasError) -> Problem:
    hint = f" ({err.hint})" if err.hint else ""
    return Problem(path, err.message + hint, err.stream)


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
        try:
            self.check_structure()
            self.check_metadata()
            self.check_presence()
            if self.opts.decode:
                self.check_messages()
            self.check_rates_and_gaps()
            self.check_overlap()
        except MitasError as err:  # the indexes or the data are damaged: what was found so far
            self.add(err.message, err.stream, err.time_ns)
        return self.problems

    def check_structure(self) -> None:
        """Index structure without reading every byte: statistics against message indexes (on
        ``streams``), each uncompressed chunk's message index against its records, and the
        attachments' records and CRCs."""
        self.reader.streams  # noqa: B018  # counts checked against the statistics
        self.reader.check_indexes()
        for index in self.reader.attachment_indexes:
            check_attachment(self.reader.file_view, index, path=self.path)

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
        seen: dict[int, list[tuple[int, int, int, int]]] = {}  # channel -> messages in file
        metadata: dict[str, dict[str, str]] = {}
        attachments: dict[str, int] = {}
        try:
            with open(self.path, "rb") as f:
                for record in StreamReader(f, validate_crcs=True).records:
                    if isinstance(record, DataEnd):
                        break  # the summary's copies are compared below, not collected
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        seen.setdefault(record.channel_id, []).append(_fingerprint(record))
                        self.check_message(record, schemas, channels, last_log, last_pub)
                    elif isinstance(record, Metadata):
                        metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Attachment):
                        attachments[record.name] = crc32(record.data)
        except Exception as err:  # McapError, struct.error, lz4/zstd errors ...
            self.corrupt_data_section(err)
            return
        self.check_indexed_equals_data(seen, metadata, attachments, schemas, channels)

    def corrupt_data_section(self, err: Exception) -> None:
        """Report a data section that does not read in file order, naming the damaged chunk's
        stream and time when the indexes lead to it."""
        try:
            self.reader.check_chunks()
        except MitasError as found:
            self.add(found.message, found.stream, found.time_ns)
            return
        self.add(f"corrupt data section: {type(err).__name__}: {err}")

    def check_indexed_equals_data(
        self,
        seen: dict[int, list[tuple[int, int, int, int]]],
        metadata: dict[str, dict[str, str]],
        attachments: dict[str, int],
        schemas: dict[int, Schema],
        channels: dict[int, Channel],
    ) -> None:
        """What the summary and indexes give (what every reader returns) equals the data
        section read in file order: schemas and channels, each stream's messages, the metadata
        records and the attachments."""
        summary = self.reader.summary
        for cid in seen:
            mine, theirs = channels.get(cid), summary.channels.get(cid)
            if theirs is None or mine is None or _channel_key(mine) != _channel_key(theirs):
                self.add(f"the summary does not describe channel {cid} as the data does")
                return
            s_mine, s_theirs = schemas.get(mine.schema_id), summary.schemas.get(mine.schema_id)
            if s_mine is None or s_theirs is None or _schema_key(s_mine) != _schema_key(s_theirs):
                self.add(f"the summary does not describe schema {mine.schema_id} as the data does")
                return
        for stream in self.reader.streams:
            channel = self.reader.channel_id(stream)
            indexed = sorted(_fingerprint(m) for m in self.reader.iter_messages(stream))
            if indexed != sorted(seen.get(channel, [])):
                self.add("the indexes do not match the messages in the file", stream)
        if self.reader.records != metadata:
            self.add("the metadata index does not match the metadata records in the file")
        indexed_att = {a.name: crc32(a.data) for a in self.reader.iter_attachments()}
        if indexed_att != attachments:
            self.add("the attachment index does not match the attachments in the file")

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
        if stream in EVENT_LOG_BOUND and abs(msg.log_time - msg.publish_time) > (
            codec.MAX_EVENT_LOG_LAG_NS
        ):
            self.add(
                f"log time {(msg.log_time - msg.publish_time) / 1e6:+.0f} ms from the packet "
                f"stamp (at most ±{codec.MAX_EVENT_LOG_LAG_NS // 1_000_000} ms)",
                stream,
                msg.log_time,
            )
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
