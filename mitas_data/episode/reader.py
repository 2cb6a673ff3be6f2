"""Read episode files (format 2, and format 1): each stream as timestamps + arrays, lazily.

Example::

    from mitas_data.episode import EpisodeReader

    with EpisodeReader("ep.mcap") as ep:
        print(ep.info.task, ep.streams["gelsight"].count)
        times, frames = ep.read_images("gelsight", start_ns=t0, end_ns=t0 + 60_000_000)
        events = ep.read_events(start_ns=t0, end_ns=t1)      # EVENT_DTYPE, sorted by t

Time ranges are half-open ``[start_ns, end_ns)`` on **log time** (host receive time), answered
from the chunk index so only the chunks that overlap are read. Returned ``times`` are the
messages' **publish times** (sensor time on the host clock), which is what synchronisation uses;
for events, ``t`` is each event's own time.
"""

from __future__ import annotations

import mmap
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, NamedTuple

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, AttachmentIndex, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from ..errors import (
    DataError,
    EpisodeError,
    FormatVersionError,
    MissingStreamError,
    NotAnEpisodeError,
    TruncatedEpisodeError,
)
from . import codec
from .index import ChunkAccess, RawMessage
from .integrity import check_footer, parse_summary, read_indexed
from .metadata import EpisodeInfo, SensorInfo, sensors_from_record
from .spec import (
    CALIBRATION_RECORD,
    EPISODE_RECORD,
    EVENT_DTYPE,
    EVETAC_REFERENCE,
    FORMAT_MAJOR,
    GELSIGHT_REFERENCE,
    OUTCOME_RECORD,
    PROFILE,
    SENSORS_RECORD,
    STREAMS,
    TOPIC_TO_STREAM,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True, slots=True)
class StreamInfo:
    """Summary of one stream, from the file's index (no message is decoded).

    Attributes:
        name: stream name; topic, schema: its channel's topic and schema name.
        count: number of messages.
        first_ns, last_ns: first and last log time, int ns (0 when empty).
        log_times: every message's log time, int64 ns, sorted.
    """

    name: str
    topic: str
    schema: str
    count: int
    first_ns: int
    last_ns: int
    log_times: np.ndarray

    @property
    def duration_s(self) -> float:
        return (self.last_ns - self.first_ns) / 1e9

    @property
    def rate_hz(self) -> float:
        """Measured message rate, Hz (0 for fewer than two messages)."""
        span = self.last_ns - self.first_ns
        return (self.count - 1) / (span / 1e9) if self.count > 1 and span > 0 else 0.0


class ImageSeries(NamedTuple):
    """Image frames: ``times`` int64 (N,) publish ns, ``frames`` uint8 (N, H, W[, 3])."""

    times: np.ndarray
    frames: np.ndarray


class PoseSeries(NamedTuple):
    """End-effector poses: ``times`` (N,) ns, ``position`` (N, 3) m, ``orientation`` (N, 4) xyzw,
    ``yaw`` (N,) rad."""

    times: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    yaw: np.ndarray


class ActionSeries(NamedTuple):
    """Actions: ``times`` (N,) ns, ``delta`` (N, 4) = dx, dy, dz [m], dyaw [rad]."""

    times: np.ndarray
    delta: np.ndarray


class GripperSeries(NamedTuple):
    """Gripper: ``times`` (N,) ns, ``width`` (N,) m, ``force`` (N,) N, ``closed`` (N,) bool."""

    times: np.ndarray
    width: np.ndarray
    force: np.ndarray
    closed: np.ndarray


def check_format_version(version: str, *, path: Path) -> tuple[int, int]:
    """Parse ``MAJOR.MINOR``; a major version newer than this library's is an error."""
    try:
        major, minor = (int(v) for v in version.split(".", 1))
    except ValueError as err:
        raise EpisodeError(f"format_version {version!r} is not MAJOR.MINOR", path=path) from err
    if major > FORMAT_MAJOR:
        raise FormatVersionError(
            f"format version {version} is newer than this mitas reads ({FORMAT_MAJOR}.x)",
            path=path,
            hint="upgrade mitas (pip install -U mitas)",
        )
    return major, minor


def read_header(path: Path, f: IO[bytes]) -> Header:
    """The MCAP header record of ``f`` (read from its start), whatever its profile;
    ``NotAnEpisodeError`` for a file that is not MCAP or whose header is unreadable."""
    f.seek(0)
    head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise NotAnEpisodeError("not an MCAP file (bad magic bytes)", path=path)
    f.seek(0)
    try:
        header = next(iter(StreamReader(f, record_size_limit=1 << 20).records))
    except (McapError, struct.error, ValueError, EOFError, StopIteration) as err:
        raise NotAnEpisodeError(f"unreadable MCAP header: {err}", path=path) from err
    if not isinstance(header, Header):
        raise NotAnEpisodeError("no MCAP header record after the magic bytes", path=path)
    return header


def open_summary(path: Path, f: IO[bytes]) -> tuple[Summary, int, dict[str, dict[str, str]]]:
    """Open an MCAP file of the mitas profile: its summary (footer offsets and summary CRC
    checked first, :func:`~.integrity.check_footer`), where the summary starts (the end of the
    data section) and the metadata records by name, mapping failures to errors."""
    header = read_header(path, f)
    if header.profile != PROFILE:
        raise NotAnEpisodeError(
            f"MCAP profile is {header.profile!r}, not {PROFILE!r}",
            path=path,
            hint="convert foreign recordings with `mitas convert`",
        )
    f.seek(-len(MCAP_MAGIC), os.SEEK_END)
    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise TruncatedEpisodeError(
            "file ends before its footer (the recorder did not finish it)",
            path=path,
            hint=f"salvage it with `mitas recover {path} -o FIXED.mcap`",
        )
    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as whole:
        view = memoryview(whole)
        try:
            summary_start, _ = check_footer(view, path=path)
            if summary_start == 0:
                raise TruncatedEpisodeError(
                    "file has no summary section", path=path, hint="try `mitas recover`"
                )
            summary = parse_summary(view, summary_start, path=path)
            records: dict[str, dict[str, str]] = {}
            for index in summary.metadata_indexes:
                record = read_indexed(view, index, path=path)
                if isinstance(record, Metadata):
                    records[record.name] = dict(record.metadata)
        finally:
            view.release()
    return summary, summary_start, records


class EpisodeReader:
    """Reads one mitas episode file; a context manager.

    Args:
        path: the ``.mcap`` file.

    Raises:
        NotAnEpisodeError: not MCAP, or MCAP of another profile.
        TruncatedEpisodeError: no footer/summary (use ``mitas recover``).
        FormatVersionError: newer major format version.
        EpisodeError: missing or malformed ``mitas.episode`` metadata.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except FileNotFoundError as err:
            raise EpisodeError("no such file", path=self.path) from err
        except OSError as err:
            raise EpisodeError(f"cannot open: {err.strerror}", path=self.path) from err
        try:
            self._summary, data_end, records = open_summary(self.path, self._file)
        except (McapError, struct.error, ValueError, EOFError, OSError) as err:
            self._file.close()
            raise TruncatedEpisodeError(f"corrupt file: {err}", path=self.path) from err
        except BaseException:
            self._file.close()
            raise
        if EPISODE_RECORD not in records:
            self._file.close()
            raise EpisodeError(f"no {EPISODE_RECORD} metadata record", path=self.path)
        self.records: dict[str, dict[str, str]] = records
        episode = records[EPISODE_RECORD]
        self.format_version = check_format_version(
            episode.get("format_version", "?"), path=self.path
        )
        self.info: EpisodeInfo = EpisodeInfo.from_record(episode, path=str(self.path))
        self.sensors: dict[str, SensorInfo] = sensors_from_record(records.get(SENSORS_RECORD, {}))
        self.calibration: dict[str, str] = records.get(CALIBRATION_RECORD, {})
        self.outcome: dict[str, str] | None = records.get(OUTCOME_RECORD)
        self._channels: dict[str, Channel] = {}
        for channel in self._summary.channels.values():
            stream = channel.metadata.get("mitas.stream") or TOPIC_TO_STREAM.get(channel.topic)
            if stream in STREAMS:
                self._channels[stream] = channel
        self._streams: dict[str, StreamInfo] | None = None
        try:
            self._chunks = ChunkAccess(
                self._file,
                self._summary,
                data_end=data_end,
                path=self.path,
                streams={c.id: s for s, c in self._channels.items()},
            )
        except BaseException:
            self._file.close()
            raise

    # --- lifecycle -------------------------------------------------------------------------------

    def close(self) -> None:
        self._chunks.close()
        self._file.close()

    def __enter__(self) -> EpisodeReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- summary ---------------------------------------------------------------------------------

    @property
    def success(self) -> bool | None:
        """The recorded outcome: True, False, or None when unknown."""
        value = (self.outcome or {}).get("success", "unknown")
        return {"true": True, "false": False}.get(value)

    def schema_of(self, stream: str) -> str:
        channel = self._channel(stream)
        schema: Schema | None = self._summary.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def _channel(self, stream: str) -> Channel:
        channel = self._channels.get(stream)
        if channel is None:
            raise MissingStreamError(
                "stream is absent from the episode", path=self.path, stream=stream
            )
        return channel

    @property
    def streams(self) -> dict[str, StreamInfo]:
        """Per-stream counts and log times, read from the message indexes (nothing decoded)."""
        if self._streams is None:
            self._streams = self._index_streams()
        return self._streams

    def has(self, stream: str) -> bool:
        return stream in self._channels

    def _index_streams(self) -> dict[str, StreamInfo]:
        by_channel: dict[int, list[np.ndarray]] = {c.id: [] for c in self._channels.values()}
        for chunk in self._summary.chunk_indexes:
            for channel_id, offset in chunk.message_index_offsets.items():
                if channel_id in by_channel:
                    by_channel[channel_id].append(self._read_message_index(offset))
        out: dict[str, StreamInfo] = {}
        stats = self._summary.statistics
        for stream, channel in self._channels.items():
            parts = by_channel[channel.id]
            times = np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
            counted = None if stats is None else stats.channel_message_counts.get(channel.id, 0)
            if counted is not None and counted != len(times):
                raise EpisodeError(
                    f"message indexes list {len(times)} messages, the statistics {counted}",
                    path=self.path,
                    stream=stream,
                    hint="the file is damaged; `mitas validate` lists every problem",
                )
            out[stream] = StreamInfo(
                name=stream,
                topic=channel.topic,
                schema=self.schema_of(stream),
                count=len(times),
                first_ns=int(times[0]) if len(times) else 0,
                last_ns=int(times[-1]) if len(times) else 0,
                log_times=times,
            )
        return out

    def _read_message_index(self, offset: int) -> np.ndarray:
        return self._chunks.message_index(offset)[0]  # header checked when the file opened

    @property
    def start_ns(self) -> int:
        """Earliest log time over all streams."""
        return min((s.first_ns for s in self.streams.values() if s.count), default=0)

    @property
    def end_ns(self) -> int:
        """Latest log time over all streams."""
        return max((s.last_ns for s in self.streams.values() if s.count), default=0)

    # --- messages --------------------------------------------------------------------------------

    def iter_messages(
        self, stream: str, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        """The stream's messages with log time in [start_ns, end_ns), in log-time order, as
        zero-copy payload views (valid while the reader is open)."""
        channel = self._channel(stream)
        try:
            yield from self._chunks.messages(channel.id, start_ns=start_ns, end_ns=end_ns)
        except (struct.error, ValueError, EOFError) as err:
            raise EpisodeError(f"corrupt chunk: {err}", path=self.path, stream=stream) from err

    def iter_raw(
        self, stream: str, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[Message]:
        """Like :meth:`iter_messages`, as ``mcap.records.Message`` with copied payloads."""
        channel_id = self._channel(stream).id
        for m in self.iter_messages(stream, start_ns=start_ns, end_ns=end_ns):
            yield Message(channel_id, m.log_time, bytes(m.data), m.publish_time, m.sequence)

    def iter_images(
        self, stream: str, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (publish ns, uint8 frame) of an image stream, one at a time."""
        for m in self.iter_messages(stream, start_ns=start_ns, end_ns=end_ns):
            yield m.publish_time, self._frame(stream, m, None)

    def _frame(self, stream: str, m: RawMessage, out: np.ndarray | None) -> np.ndarray:
        """Decode one frame (into ``out`` when given and the stream is raw)."""
        schema = self.schema_of(stream)
        try:
            if schema == "foxglove.RawImage":
                view = codec.scan_raw_image(m.data)
                shape = (
                    (view.height, view.width)
                    if view.channels == 1
                    else (view.height, view.width, 3)
                )
                if out is None or out.shape != shape:
                    if out is not None:
                        raise DataError(f"frame is {shape}, the stream's first is {out.shape}")
                    out = np.empty(shape, np.uint8)
                codec.copy_raw_image(m.data, view, out)
                return out
            if schema == "foxglove.CompressedImage":
                frame = codec.scan_jpeg(m.data)[1]
            else:
                frame = codec.decode_image(schema, bytes(m.data))[1]
        except DataError as err:
            raise EpisodeError(
                f"cannot decode frame: {err.message}",
                path=self.path,
                stream=stream,
                time_ns=m.log_time,
            ) from err
        if out is not None:
            if out.shape != frame.shape:
                raise EpisodeError(
                    f"frame is {frame.shape}, the stream's first is {out.shape}",
                    path=self.path,
                    stream=stream,
                    time_ns=m.log_time,
                )
            out[...] = frame
            return out
        return frame

    def read_images(
        self, stream: str, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> ImageSeries:
        """All frames of an image stream in [start_ns, end_ns) (log time), stacked."""
        messages = list(self.iter_messages(stream, start_ns=start_ns, end_ns=end_ns))
        times = np.array([m.publish_time for m in messages], np.int64)
        if not messages:
            return ImageSeries(times, np.zeros((0, *self._image_shape(stream)), np.uint8))
        first = self._frame(stream, messages[0], None)
        frames = np.empty((len(messages), *first.shape), np.uint8)
        frames[0] = first
        for i, m in enumerate(messages[1:], start=1):
            self._frame(stream, m, frames[i])
        return ImageSeries(times, frames)

    def _image_shape(self, stream: str) -> tuple[int, ...]:
        info = self.sensors.get(stream)
        h, w = (info.height, info.width) if info else (0, 0)
        return (h, w) if stream == "evetac_frames" else (h, w, 3)

    def read_events(self, *, start_ns: int | None = None, end_ns: int | None = None) -> np.ndarray:
        """Evetac events whose own time ``t`` lies in [start_ns, end_ns), as ``EVENT_DTYPE``,
        whatever the packets' log (receive) lag.

        Packets are selected by log time: a packet's events lie within 100 ms after its stamp
        (:data:`~.codec.MAX_PACKET_SPAN_NS`) and its log time within ±500 ms of the stamp
        (:data:`~.codec.MAX_EVENT_LOG_LAG_NS`), so the packets logged in
        ``[start_ns − 600 ms, end_ns + 500 ms)`` are read and filtered by event time.
        """
        lag = codec.MAX_EVENT_LOG_LAG_NS
        lo = None if start_ns is None else max(0, start_ns - codec.MAX_PACKET_SPAN_NS - lag)
        hi = None if end_ns is None else end_ns + lag
        channel = self._channel("evetac")
        _, chunks, offsets = self._chunks.select(channel.id, start_ns=lo, end_ns=hi)
        # Format-2 packets hold EVENT_DTYPE bytes: (record buffer, start, end) spans to copy.
        spans: list[tuple[memoryview, np.ndarray, np.ndarray]] = []
        others: list[np.ndarray] = []  # packets in another layout, decoded one by one
        cuts = np.flatnonzero(np.diff(chunks)) + 1
        for part in np.split(np.arange(len(chunks)), cuts) if len(chunks) else []:
            chunk = self._summary.chunk_indexes[int(chunks[part[0]])]
            buf = self._chunks.records(chunk)
            found = codec.locate_event_blobs(
                np.frombuffer(buf, np.uint8), offsets[part], channel.id
            )
            if found is not None:
                spans.append((buf, found[1], found[2]))
            else:  # not our exact serialisation (or format 1): scan each packet
                others.extend(self._scan_packets(buf, offsets[part]))
        nbytes = sum(int((e - s).sum()) for _, s, e in spans)
        events = np.empty(nbytes // EVENT_DTYPE.itemsize, EVENT_DTYPE)
        # memoryview slices: about half the per-packet cost of ndarray slicing (~0.3 µs)
        out = events.view(np.uint8).data
        firsts = []  # index of each packet's first event
        k = 0
        for buf, starts, ends in spans:
            for s0, e0 in zip(starts.tolist(), ends.tolist(), strict=True):
                firsts.append(k)
                out[k : k + e0 - s0] = buf[s0:e0]
                k += e0 - s0
        t = events["t"]
        # Events are sorted within a packet (a format rule that validate checks), so the
        # stream is sorted when no packet starts before the previous one ends.
        heads = np.array(firsts, np.int64) // EVENT_DTYPE.itemsize
        heads = heads[(heads > 0) & (heads < len(t))]
        unsorted = bool(np.any(t[heads] < t[heads - 1]))
        if others:
            events = np.concatenate([events, *others])
            t = events["t"]
            unsorted = bool(np.any(t[1:] < t[:-1]))
        if unsorted:
            order = np.argsort(t, kind="stable")
            events, t = events[order], t[order]
        if start_ns is not None or end_ns is not None:
            keep = np.ones(len(events), bool)
            if start_ns is not None:
                keep &= t >= start_ns
            if end_ns is not None:
                keep &= t < end_ns
            events = events[keep]
        return events

    def read_poses(self, *, start_ns: int | None = None, end_ns: int | None = None) -> PoseSeries:
        """End-effector poses in [start_ns, end_ns)."""
        rows = [
            self._decode("ee_pose", m, codec.decode_pose)
            for m in self.iter_messages("ee_pose", start_ns=start_ns, end_ns=end_ns)
        ]
        times = np.array([r[0] for r in rows], np.int64)
        pos = np.array([r[1] for r in rows], float).reshape(-1, 3)
        quat = np.array([r[2] for r in rows], float).reshape(-1, 4)
        return PoseSeries(times, pos, quat, codec.quaternion_to_yaw(quat))

    def read_actions(
        self, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> ActionSeries:
        """Actions in [start_ns, end_ns)."""
        rows = [
            self._decode("action", m, codec.decode_action)
            for m in self.iter_messages("action", start_ns=start_ns, end_ns=end_ns)
        ]
        times = np.array([r[0] for r in rows], np.int64)
        return ActionSeries(times, np.array([r[1] for r in rows], float).reshape(-1, 4))

    def read_gripper(
        self, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> GripperSeries:
        """Gripper states in [start_ns, end_ns)."""
        rows = [
            self._decode("gripper", m, codec.decode_gripper)
            for m in self.iter_messages("gripper", start_ns=start_ns, end_ns=end_ns)
        ]
        return GripperSeries(
            np.array([r[0] for r in rows], np.int64),
            np.array([r[1] for r in rows], float),
            np.array([r[2] for r in rows], float),
            np.array([r[3] for r in rows], bool),
        )

    def attachment_names(self) -> list[str]:
        """Names of the file's attachments, from the summary."""
        return [a.name for a in self._summary.attachment_indexes]

    @property
    def attachment_indexes(self) -> list[AttachmentIndex]:
        """The summary's attachment index entries (offset, length, name, ...)."""
        return list(self._summary.attachment_indexes)

    def iter_attachments(self) -> Iterator[Attachment]:
        """Every attachment, through the summary's index, each checked against its CRC."""
        for index in self._summary.attachment_indexes:
            record = read_indexed(self._chunks.view, index, path=self.path)
            if isinstance(record, Attachment):
                yield record

    @property
    def summary(self) -> Summary:
        """The file's (CRC-checked) MCAP summary: schemas, channels, indexes, statistics."""
        return self._summary

    @property
    def file_view(self) -> memoryview:
        """The whole file, read-only and zero-copy (valid while the reader is open)."""
        return self._chunks.view

    def channel_id(self, stream: str) -> int:
        """The MCAP channel id of a stream."""
        return self._channel(stream).id

    def check_indexes(self) -> None:
        """Check every uncompressed chunk's message indexes against its records (no CRC, no
        decompression): what ``validate --quick`` adds to the checks made when opening."""
        for chunk in self._summary.chunk_indexes:
            self._chunks.check_index(chunk)

    def check_chunks(self) -> None:
        """Read every chunk once: CRC, decompression and message indexes (an
        :class:`EpisodeError` naming the first damaged chunk's stream and time)."""
        for chunk in self._summary.chunk_indexes:
            self._chunks.records(chunk)

    def reference(self, sensor: str) -> np.ndarray | None:
        """No-contact reference frame of ``gelsight`` (RGB) or ``evetac`` (mono), if attached."""
        name = {"gelsight": GELSIGHT_REFERENCE, "evetac": EVETAC_REFERENCE}.get(sensor)
        for attachment in self.iter_attachments():
            if attachment.name == name:
                flag = cv2.IMREAD_COLOR if sensor == "gelsight" else cv2.IMREAD_GRAYSCALE
                img = cv2.imdecode(np.frombuffer(attachment.data, np.uint8), flag)
                if img is None:
                    raise EpisodeError(f"attachment {name} is not a PNG image", path=self.path)
                return np.ascontiguousarray(img[..., ::-1]) if img.ndim == 3 else img
        return None

    def _scan_packets(self, buf: memoryview, offsets: np.ndarray) -> list[np.ndarray]:
        """Per-packet fallback of :func:`codec.locate_event_blobs` (any field order, format 1
        layout): the events of each packet."""
        out = []
        for o in offsets.tolist():
            _op, length, _ch, _seq, log, _pub = struct.unpack_from("<BQHIQQ", buf, o)
            payload = buf[o + 31 : o + 9 + length]
            try:
                stamp, span, stride = codec.scan_event_packet(payload)
            except DataError as err:
                raise EpisodeError(
                    f"cannot decode event packet: {err.message}",
                    path=self.path,
                    stream="evetac",
                    time_ns=log,
                ) from err
            out.append(
                codec.unpack_events(payload[span[0] : span[1]], stride=stride, stamp_ns=stamp)
            )
        return out

    def _decode(self, stream: str, message: Message | RawMessage, fn: Any) -> Any:
        try:
            return fn(bytes(message.data))
        except Exception as err:  # DataError, protobuf DecodeError
            raise EpisodeError(
                f"cannot decode message: {err}",
                path=self.path,
                stream=stream,
                time_ns=message.log_time,
            ) from err
