"""Write one episode file (format 2).

Example, for a lab with its own rig::

    from mitas_data.episode import EpisodeWriter, EpisodeInfo, SensorInfo

    info = EpisodeInfo(task="key_insertion", episode_index=0, operator="jdoe", robot="franka-fr3")
    sensors = {"wrist": SensorInfo("RealSense D435", "123", 640, 480, 25.0), ...}
    with EpisodeWriter("ep.mcap", info=info, sensors=sensors) as w:
        w.write_image("wrist", t_ns, rgb)          # JPEG
        w.write_image("gelsight", t_ns, rgb)       # lossless
        w.write_events(t_ns, events)               # EVENT_DTYPE array, one ~1 ms packet
        w.write_pose(t_ns, position_m=(x, y, z), yaw_rad=yaw)
        w.write_action(t_ns, (dx, dy, dz, dyaw))
        w.set_outcome(success=True)

The file is written as ``ep.mcap.partial`` and renamed to ``ep.mcap`` only when it is finished
cleanly, so a file under its final name is always complete. The writer flushes a chunk whenever
a second of log time has passed (optionally wall time too), so a killed recorder loses at most
about a second; ``mitas recover`` salvages the rest of the ``.partial`` file.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import cv2
import lz4.frame
import numpy as np
import zstandard
from isal.isal_zlib import crc32  # zlib's CRC-32, ~5x faster (ISA-L)
from mcap.records import ChunkIndex
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from .. import __version__
from ..errors import EpisodeWriteError, OutputExistsError
from . import codec
from .metadata import EpisodeInfo, SensorInfo, sensors_to_record
from .spec import (
    CALIBRATION_RECORD,
    EPISODE_RECORD,
    EVENT_DTYPE,
    EVETAC_REFERENCE,
    GELSIGHT_REFERENCE,
    OUTCOME_RECORD,
    PROFILE,
    SENSORS_RECORD,
    STREAMS,
)

PARTIAL_SUFFIX = ".partial"
_REFERENCE_NAMES = {"gelsight": GELSIGHT_REFERENCE, "evetac": EVETAC_REFERENCE}


def partial_path(path: Path) -> Path:
    """Where an unfinished episode bound for ``path`` is written."""
    return path.with_name(path.name + PARTIAL_SUFFIX)


class EpisodeWriter:
    """Writes one mitas episode; streams are registered on their first message.

    Args:
        path: final file name (``.mcap``).
        info: the ``mitas.episode`` record, written at once.
        sensors: per-stream sensor descriptions (``mitas.sensors``), written at once.
        calibration: free-form ``<sensor>.<name>`` → value strings (``mitas.calibration``).
        overwrite: replace an existing episode (or leftover ``.partial``) at ``path``.
        jpeg_quality: JPEG quality of the wrist stream, 1–100.
        flush_interval_s: write the buffered chunks after this much log time, s.
        chunk_size: write a stream's chunk early once it holds this many bytes.
        compression: chunk compression per stream, ``none``, ``lz4`` or ``zstd`` (default
            :data:`DEFAULT_COMPRESSION`: only the integrated event images, which are mostly
            the 127 grey, are compressed, with lz4; JPEG and sensor noise gain little and cost
            CPU).
        flush_on_wall_time: also flush after ``flush_interval_s`` of wall time (for live rigs;
            off makes chunking depend on the data alone, so equal input gives equal bytes).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        info: EpisodeInfo,
        sensors: Mapping[str, SensorInfo],
        calibration: Mapping[str, str] | None = None,
        overwrite: bool = False,
        jpeg_quality: int = 90,
        flush_interval_s: float = 1.0,
        chunk_size: int = 8 * 1024 * 1024,
        flush_on_wall_time: bool = False,
        compression: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.partial = partial_path(self.path)
        unknown = sorted(set(sensors) - set(STREAMS))
        if unknown:
            raise EpisodeWriteError(f"unknown stream(s) {', '.join(unknown)}", path=self.path)
        if not 1 <= jpeg_quality <= 100:
            raise EpisodeWriteError(f"jpeg_quality {jpeg_quality} is not in 1..100")
        for target in (self.path, self.partial):
            if target.exists() and not overwrite:
                raise OutputExistsError(
                    "file exists",
                    path=target,
                    hint="pass overwrite=True (--overwrite) to replace it",
                )
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: IO[bytes] = open(self.partial, "wb")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise EpisodeWriteError(
                f"cannot write here: {err.strerror}", path=self.partial
            ) from err
        comp = {**DEFAULT_COMPRESSION, **(compression or {})}
        bad = {k: v for k, v in comp.items() if k not in STREAMS or v not in _COMPRESSION}
        if bad:
            raise EpisodeWriteError(f"bad compression setting(s) {bad}", path=self.path)
        self._compression = {k: _COMPRESSION[v] for k, v in comp.items()}
        self._chunk_size = chunk_size
        # The mcap Writer writes header, schemas, channels, metadata, attachments and the summary;
        # the chunks, one per stream per flush, are serialised here (see _write_chunk).
        # The mcap Writer's data-section CRC covers what it writes; _write_data adds the rest.
        self._mcap = McapWriter(
            self._file,
            use_chunking=False,
            compression=CompressionType.NONE,
            enable_data_crcs=True,
        )
        self._mcap.start(profile=PROFILE, library=f"mitas {__version__}")
        self._mcap.add_metadata(EPISODE_RECORD, info.to_record())
        self._mcap.add_metadata(SENSORS_RECORD, sensors_to_record(sensors))
        self._mcap.add_metadata(
            CALIBRATION_RECORD, {str(k): str(v) for k, v in (calibration or {}).items()}
        )
        self._file.flush()
        self.info = info
        self.sensors = dict(sensors)
        self._jpeg_quality = jpeg_quality
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._flush_on_wall = flush_on_wall_time
        self._flush_wall = time.monotonic()
        self._flush_log: int | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._last: dict[str, int] = {}
        self._shapes: dict[str, tuple[int, ...]] = {}
        self.counts: dict[str, int] = {}
        self._pending: dict[str, list[tuple[int, bytes, int, int]]] = {}
        self._pending_bytes: dict[str, int] = {}
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._outcome: dict[str, str] | None = None
        self._closed = False

    # --- context manager ----------------------------------------------------------------------

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        else:
            self.abort(reason=f"{exc_type.__name__ if exc_type else 'error'}: {exc}")

    # --- streams --------------------------------------------------------------------------------

    def _channel(self, stream: str) -> int:
        channel = self._channels.get(stream)
        if channel is not None:
            return channel
        spec = STREAMS[stream]
        schema_id = self._schemas.get(spec.schema)
        if schema_id is None:
            fds = build_file_descriptor_set(codec.MESSAGE_TYPES[spec.schema])
            schema_id = self._mcap.register_schema(
                name=spec.schema, encoding=SchemaEncoding.Protobuf, data=fds.SerializeToString()
            )
            self._schemas[spec.schema] = schema_id
        channel = self._mcap.register_channel(
            topic=spec.topic,
            message_encoding=MessageEncoding.Protobuf,
            schema_id=schema_id,
            metadata={"mitas.stream": stream},
        )
        self._channels[stream] = channel
        return channel

    def _check_time(self, stream: str, t_ns: int) -> int:
        if self._closed:
            raise EpisodeWriteError("writer is closed", path=self.path, stream=stream)
        t = int(t_ns)
        last = self._last.get(stream)
        if last is not None and t <= last:
            raise EpisodeWriteError(
                f"timestamp {t} ns is not after the previous one ({last} ns)",
                path=self.path,
                stream=stream,
                time_ns=t,
            )
        return t

    def _add(self, stream: str, t: int, data: bytes, publish: int) -> None:
        self._channel(stream)
        seq = self.counts.get(stream, 0)
        self._pending.setdefault(stream, []).append((t, data, publish, seq))
        size = self._pending_bytes[stream] = self._pending_bytes.get(stream, 0) + len(data)
        if size >= self._chunk_size:
            self._write_chunks([stream])
        self.counts[stream] = seq + 1
        self._last[stream] = t
        self._first_ns = t if self._first_ns is None else min(self._first_ns, t)
        self._last_ns = t if self._last_ns is None else max(self._last_ns, t)
        self._maybe_flush(t)

    def _maybe_flush(self, t: int) -> None:
        if self._flush_log is None:
            self._flush_log = t
        now = time.monotonic()
        if t - self._flush_log >= self._flush_interval_ns or (
            self._flush_on_wall and (now - self._flush_wall) * 1e9 >= self._flush_interval_ns
        ):
            self.flush()
            self._flush_log = t
            self._flush_wall = now

    def flush(self) -> None:
        """Write every buffered message, one chunk per stream, and push it to the OS."""
        self._write_chunks(list(self._pending))

    def _write_chunks(self, streams: list[str]) -> None:
        for stream in streams:
            messages = self._pending.pop(stream, [])
            self._pending_bytes.pop(stream, None)
            if messages:
                self._write_chunk(self._channels[stream], messages, self._compression.get(stream))

    def _write_chunk(
        self,
        channel: int,
        messages: list[tuple[int, bytes, int, int]],
        compression: CompressionType | None,
    ) -> None:
        """One MCAP chunk of one channel's ``messages`` (log, data, publish, sequence), its
        message index, and their entries in the summary, straight to the file: the records are
        joined once and written once (the mcap Writer copies every byte four times)."""
        mw = self._mcap
        mw._Writer__flush()  # type: ignore[attr-defined]  # schemas, channels, metadata first
        parts: list[bytes] = []
        index = bytearray()
        offset = 0
        for t, data, publish, seq in messages:
            head = _MESSAGE_HEAD.pack(0x05, 22 + len(data), channel, seq, t, publish)
            index += _INDEX_ENTRY.pack(t, offset)
            offset += len(head) + len(data)
            parts += (head, data)
        records = b"".join(parts)
        if compression == CompressionType.LZ4:
            kind, body = "lz4", lz4.frame.compress(records)
        elif compression == CompressionType.ZSTD:
            kind, body = "zstd", zstandard.compress(records)
        else:
            kind, body = "", records
        start, end = messages[0][0], messages[-1][0]  # log times increase per stream
        name = kind.encode()
        header = _CHUNK_HEAD.pack(
            0x06,
            8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(body),
            start,
            end,
            len(records),
            crc32(records),
            len(name),
        )
        f = self._file
        chunk_at = f.tell()
        self._write_data(header + name + len(body).to_bytes(8, "little"), body)
        index_at = f.tell()
        self._write_data(_INDEX_HEAD.pack(0x07, 2 + 4 + len(index), channel, len(index)) + index)
        mw._Writer__chunk_indices.append(  # type: ignore[attr-defined]
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_at,
                chunk_length=index_at - chunk_at,
                message_index_offsets={channel: index_at},
                message_index_length=f.tell() - index_at,
                compression=kind,
                compressed_size=len(body),
                uncompressed_size=len(records),
            )
        )
        stats = mw._Writer__statistics  # type: ignore[attr-defined]
        stats.message_start_time = (
            start if stats.message_count == 0 else min(start, stats.message_start_time)
        )
        stats.message_end_time = max(end, stats.message_end_time)
        stats.message_count += len(messages)
        stats.channel_message_counts[channel] += len(messages)
        stats.chunk_count += 1
        f.flush()

    def _write_data(self, *parts: bytes) -> None:
        """Write data-section bytes past the mcap Writer, keeping its data-section CRC (which
        ``finish`` writes into the DataEnd record) equal to the CRC of every byte so far."""
        mw = self._mcap
        crc = mw._Writer__data_section_crc  # type: ignore[attr-defined]
        for part in parts:
            self._file.write(part)
            crc = crc32(part, crc)
        mw._Writer__data_section_crc = crc  # type: ignore[attr-defined]

    def _check_shape(self, stream: str, t: int, shape: tuple[int, ...]) -> None:
        first = self._shapes.setdefault(stream, shape)
        if first != shape:
            raise EpisodeWriteError(
                f"image shape {shape} differs from the stream's {first}",
                path=self.path,
                stream=stream,
                time_ns=t,
            )

    # --- public writes ---------------------------------------------------------------------------

    def write_image(
        self, stream: str, t_ns: int, image: np.ndarray, *, publish_ns: int | None = None
    ) -> None:
        """Write one frame of ``wrist`` (RGB, JPEG), ``gelsight`` (RGB, lossless) or
        ``evetac_frames`` (mono, lossless, 127 = no event). ``image`` is uint8 (H, W, 3) or (H, W).
        """
        spec = STREAMS.get(stream)
        if spec is None or spec.kind != "image":
            raise EpisodeWriteError(f"{stream!r} is not an image stream", path=self.path)
        t = self._check_time(stream, t_ns)
        want_rgb = stream != "evetac_frames"
        ok_shape = image.ndim == 3 and image.shape[2] == 3 if want_rgb else image.ndim == 2
        if image.dtype != np.uint8 or not ok_shape:
            need = "uint8 (H, W, 3) RGB" if want_rgb else "uint8 (H, W) mono"
            raise EpisodeWriteError(
                f"image must be {need}, got {image.dtype} {image.shape}",
                path=self.path,
                stream=stream,
                time_ns=t,
            )
        self._check_shape(stream, t, image.shape)
        pub = _publish(t, publish_ns)
        if spec.schema == "foxglove.CompressedImage":
            data = codec.encode_jpeg(pub, image, frame_id=spec.frame_id, quality=self._jpeg_quality)
        else:
            data = codec.encode_raw(pub, image, frame_id=spec.frame_id)
        self._add(stream, t, data, pub)

    def write_events(self, t_ns: int, events: np.ndarray, *, publish_ns: int | None = None) -> None:
        """Write one packet of Evetac events (``EVENT_DTYPE``) received at ``t_ns``.

        The packet is stamped with ``publish_ns`` (default ``t_ns``); event times must be sorted
        and lie in [stamp, stamp + 100 ms), and ``t_ns`` within ±500 ms of the stamp
        (:data:`~mitas_data.episode.codec.MAX_EVENT_LOG_LAG_NS`). An empty packet is allowed
        (and expected: a sensor sends packets at its rate even when nothing happens).
        """
        t = self._check_time("evetac", t_ns)
        pub = _publish(t, publish_ns)
        if abs(t - pub) > codec.MAX_EVENT_LOG_LAG_NS:
            raise EpisodeWriteError(
                f"log time is {(t - pub) / 1e6:+.1f} ms from the packet stamp; at most "
                f"±{codec.MAX_EVENT_LOG_LAG_NS // 1_000_000} ms (clamp with "
                "codec.bounded_log_time)",
                path=self.path,
                stream="evetac",
                time_ns=t,
            )
        if events.dtype != EVENT_DTYPE:
            events = _as_events(events, self.path, t)
        if len(events):
            ts = events["t"]
            if (
                ts[0] < pub
                or ts[-1] >= pub + codec.MAX_PACKET_SPAN_NS
                or not (ts[1:] >= ts[:-1]).all()
            ):
                raise EpisodeWriteError(
                    "event times must be sorted and within [stamp, stamp + 100 ms)",
                    path=self.path,
                    stream="evetac",
                    time_ns=t,
                )
        data = codec.encode_events(pub, events, frame_id=STREAMS["evetac"].frame_id)
        self._add("evetac", t, data, pub)

    def write_pose(
        self,
        t_ns: int,
        *,
        position_m: Sequence[float] | np.ndarray,
        yaw_rad: float | None = None,
        orientation_xyzw: Sequence[float] | np.ndarray | None = None,
        publish_ns: int | None = None,
    ) -> None:
        """Write the end-effector pose in the robot base frame: position in m and either a yaw
        about z in rad or a full quaternion (x, y, z, w)."""
        t = self._check_time("ee_pose", t_ns)
        if (yaw_rad is None) == (orientation_xyzw is None):
            raise EpisodeWriteError(
                "give exactly one of yaw_rad and orientation_xyzw", path=self.path, stream="ee_pose"
            )
        q = codec.yaw_to_quaternion(float(yaw_rad)) if yaw_rad is not None else orientation_xyzw
        pub = _publish(t, publish_ns)
        position = np.asarray(position_m, float)
        data = codec.encode_pose(pub, position, np.asarray(q, float), frame_id="base")
        self._add("ee_pose", t, data, pub)

    def write_action(
        self, t_ns: int, delta: Sequence[float] | np.ndarray, *, publish_ns: int | None = None
    ) -> None:
        """Write one commanded delta (dx, dy, dz in m, dyaw in rad) in the end-effector frame."""
        t = self._check_time("action", t_ns)
        d = np.asarray(delta, float)
        if d.shape != (4,) or not np.all(np.isfinite(d)):
            raise EpisodeWriteError(
                f"action must be 4 finite numbers, got {d.tolist()}",
                path=self.path,
                stream="action",
                time_ns=t,
            )
        pub = _publish(t, publish_ns)
        self._add("action", t, codec.encode_action(pub, d, frame_id="ee"), pub)

    def write_gripper(
        self,
        t_ns: int,
        *,
        width_m: float,
        force_n: float = float("nan"),
        closed: bool = True,
        publish_ns: int | None = None,
    ) -> None:
        """Write the gripper state: opening in m, grasp force in N."""
        t = self._check_time("gripper", t_ns)
        pub = _publish(t, publish_ns)
        data = codec.encode_gripper(
            pub, width_m=width_m, force_n=force_n, closed=closed, frame_id="gripper"
        )
        self._add("gripper", t, data, pub)

    def add_reference(self, sensor: str, image: np.ndarray) -> None:
        """Attach the no-contact reference frame of ``gelsight`` (RGB) or ``evetac`` (mono), PNG."""
        name = _REFERENCE_NAMES.get(sensor)
        if name is None:
            raise EpisodeWriteError(f"no reference frame for {sensor!r}", path=self.path)
        img = image[..., ::-1] if image.ndim == 3 else image
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
        if not ok or image.dtype != np.uint8:
            raise EpisodeWriteError(
                "reference must be a uint8 image", path=self.path, stream=sensor
            )
        t = self._first_ns or 0
        self._mcap.add_attachment(
            create_time=0, log_time=t, name=name, media_type="image/png", data=buf.tobytes()
        )

    def set_outcome(self, *, success: bool | None, extra: Mapping[str, str] | None = None) -> None:
        """Record the episode's outcome (written into ``mitas.outcome`` when the file is closed)."""
        outcome = {str(k): str(v) for k, v in (extra or {}).items()}
        outcome["success"] = "unknown" if success is None else str(bool(success)).lower()
        self._outcome = outcome

    # --- finishing -----------------------------------------------------------------------------

    def _finish(self, outcome: dict[str, str]) -> None:
        if self._first_ns is not None and self._last_ns is not None:
            outcome.setdefault("duration_s", f"{(self._last_ns - self._first_ns) / 1e9:.6f}")
        for stream, n in sorted(self.counts.items()):
            outcome.setdefault(f"count.{stream}", str(n))
        self.flush()
        self._mcap.add_metadata(OUTCOME_RECORD, outcome)
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self._closed = True

    def close(self) -> Path:
        """Finish the file (index, summary, footer) and move it to its final name."""
        if self._closed:
            return self.path
        self._finish(dict(self._outcome or {"success": "unknown"}))
        os.replace(self.partial, self.path)
        return self.path

    def abort(self, *, reason: str) -> Path:
        """Finish the file but leave it under its ``.partial`` name, marked aborted."""
        if self._closed:
            return self.partial
        outcome = dict(self._outcome or {"success": "unknown"})
        outcome.update(aborted="true", abort_reason=reason[:500])
        self._finish(outcome)
        return self.partial


#: Chunk compression per stream unless the caller says otherwise (others: none).
DEFAULT_COMPRESSION: dict[str, str] = {"evetac_frames": "lz4"}
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_INDEX_ENTRY = struct.Struct("<QQ")  # log time, offset in the chunk's records
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel, entries' byte length
_CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start, end, size, crc, len(name)

_COMPRESSION = {
    "none": CompressionType.NONE,
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
}


def _publish(t: int, publish_ns: int | None) -> int:
    return t if publish_ns is None else int(publish_ns)


def _as_events(events: Any, path: Path, t: int) -> np.ndarray:
    names = getattr(getattr(events, "dtype", None), "names", None) or ()
    if not {"t", "x", "y", "p"} <= set(names):
        raise EpisodeWriteError(
            "events must be a structured array with fields t, x, y, p",
            path=path,
            stream="evetac",
            time_ns=t,
        )
    out = np.empty(len(events), EVENT_DTYPE)
    for name in ("t", "x", "y", "p"):
        out[name] = events[name]
    return out
