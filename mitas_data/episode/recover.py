"""Salvage a truncated or killed recording into a valid, indexed episode file.

The writer flushes a chunk about every second, so a killed recorder leaves a file whose data
section holds every chunk but the one in progress. We read the records sequentially (CRCs
checked) until the first incomplete or corrupt one, and copy schemas, channels, messages,
metadata and attachments into a new file. An outcome record marks the copy ``recovered``.

A kill in the middle of a flush can leave one stream's last chunk on disk and not the others';
the copy then ends every stream at the earliest end among the required streams (when that is
within :data:`TRIM_WITHIN_NS` of the latest end), so that the streams of the recovered file
cover the same time, as ``validate`` requires.
"""

from __future__ import annotations

import os
import struct
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from .. import __version__
from ..errors import EpisodeError, EpisodeWriteError, NotAnEpisodeError
from .reader import MCAP_MAGIC
from .spec import OUTCOME_RECORD, PROFILE, REQUIRED_STREAMS, TOPIC_TO_STREAM
from .writer import PARTIAL_SUFFIX

#: Streams that end at most this much before the latest one are treated as cut by the crash
#: (two flush periods); an earlier end is the data's own (a sensor that stopped) and is kept.
TRIM_WITHIN_NS = 2_000_000_000


@dataclass(frozen=True, slots=True)
class RecoveryReport:
    """What :func:`recover_episode` kept.

    Attributes:
        source, output: the broken file and the recovered one.
        complete: the source was intact (it had its footer); nothing was lost.
        kept: messages kept per stream.
        trimmed: salvaged messages left out per stream to end the streams together.
        last_ns: last kept log time per stream, int ns.
        bytes_read: bytes of the source that were salvaged; bytes_lost: the rest.
        stop_reason: why reading stopped (empty when the source was complete).
    """

    source: Path
    output: Path
    complete: bool
    kept: dict[str, int] = field(default_factory=dict)
    last_ns: dict[str, int] = field(default_factory=dict)
    first_ns: int = 0
    trimmed: dict[str, int] = field(default_factory=dict)
    bytes_read: int = 0
    bytes_lost: int = 0
    stop_reason: str = ""

    @property
    def duration_s(self) -> float:
        """Span of the kept messages, s."""
        return (max(self.last_ns.values(), default=self.first_ns) - self.first_ns) / 1e9


def default_output(source: Path) -> Path:
    """``ep.mcap.partial`` → ``ep.mcap``; ``ep.mcap`` → ``ep.recovered.mcap``."""
    if source.name.endswith(PARTIAL_SUFFIX):
        return source.with_name(source.name[: -len(PARTIAL_SUFFIX)])
    return source.with_name(source.stem + ".recovered.mcap")


def recover_episode(
    source: str | Path, output: str | Path | None = None, *, overwrite: bool = False
) -> RecoveryReport:
    """Copy every complete record of ``source`` into a valid file at ``output``.

    The output is written to a temporary name and moved into place only when finished.
    """
    src = Path(source)
    dst = Path(output) if output is not None else default_output(src)
    if not src.exists():
        raise EpisodeError("no such file", path=src)
    if dst.resolve() == src.resolve():
        raise EpisodeWriteError("output would overwrite the source", path=dst)
    if dst.exists() and not overwrite:
        raise EpisodeWriteError("file exists", path=dst, hint="pass --overwrite to replace it")
    with open(src, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise NotAnEpisodeError("not an MCAP file (bad magic bytes)", path=src)
    tmp = dst.with_name(dst.name + ".recovering")
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        out = open(tmp, "wb")  # noqa: SIM115 - closed below
    except OSError as err:
        raise EpisodeWriteError(f"cannot write here: {err.strerror}", path=tmp) from err
    try:
        report = _copy(src, out, dst)
    except BaseException:
        out.close()
        tmp.unlink(missing_ok=True)
        raise
    out.close()
    os.replace(tmp, dst)
    return report


def _stream_of(channel: Channel) -> str:
    """The mitas stream a channel carries (its topic when it is not one of ours)."""
    return channel.metadata.get("mitas.stream", TOPIC_TO_STREAM.get(channel.topic, channel.topic))


def _stream_ends(src: Path) -> tuple[dict[str, int], bool]:
    """Last log time per stream among the readable records, and whether the file is complete.

    A file that ends in the closing magic bytes was finished by its writer: it is complete, and
    is not read for this."""
    size = src.stat().st_size
    if size > 2 * len(MCAP_MAGIC):
        with open(src, "rb") as f:
            f.seek(size - len(MCAP_MAGIC))
            if f.read() == MCAP_MAGIC:
                return {}, True
    streams: dict[int, str] = {}
    ends: dict[str, int] = {}
    with open(src, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Channel):
                    streams[record.id] = _stream_of(record)
                elif isinstance(record, Message) and record.channel_id in streams:
                    name = streams[record.channel_id]
                    ends[name] = max(ends.get(name, 0), record.log_time)
                elif isinstance(record, Footer):
                    return ends, True
        except (McapError, struct.error, ValueError, EOFError):
            pass
    return ends, False


def _common_end(ends: dict[str, int]) -> int | None:
    """The log time to end every stream at, or None to keep everything."""
    required = [ends[s] for s in REQUIRED_STREAMS if s in ends]
    if not required:
        return None
    cut, latest = min(required), max(ends.values())
    return cut if 0 < latest - cut <= TRIM_WITHIN_NS else None


def _copy(src: Path, out: object, dst: Path) -> RecoveryReport:
    ends, intact = _stream_ends(src)
    cut = None if intact else _common_end(ends)
    trimmed: dict[str, int] = defaultdict(int)
    writer: McapWriter | None = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    streams: dict[int, str] = {}
    kept: dict[str, int] = defaultdict(int)
    last_ns: dict[str, int] = {}
    first_ns: int | None = None
    outcome: dict[str, str] | None = None
    complete = False
    stop_reason = ""
    size = src.stat().st_size
    good_offset = 0
    with open(src, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    if record.profile != PROFILE:
                        raise NotAnEpisodeError(
                            f"MCAP profile is {record.profile!r}, not {PROFILE!r}", path=src
                        )
                    writer = McapWriter(out, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
                    writer.start(profile=PROFILE, library=f"mitas {__version__} (recovered)")
                    continue
                if writer is None:
                    raise NotAnEpisodeError("MCAP file does not start with a header", path=src)
                if isinstance(record, Schema):
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data
                        )
                elif isinstance(record, Channel):
                    if record.id not in channel_ids:
                        channel_ids[record.id] = writer.register_channel(
                            topic=record.topic,
                            message_encoding=record.message_encoding,
                            schema_id=schema_ids.get(record.schema_id, 0),
                            metadata=dict(record.metadata),
                        )
                        streams[record.id] = _stream_of(record)
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    if cut is not None and record.log_time > cut:
                        trimmed[streams[record.channel_id]] += 1
                        continue
                    writer.add_message(
                        channel_id=channel_ids[record.channel_id],
                        log_time=record.log_time,
                        data=record.data,
                        publish_time=record.publish_time,
                        sequence=record.sequence,
                    )
                    name = streams[record.channel_id]
                    kept[name] += 1
                    last_ns[name] = max(last_ns.get(name, 0), record.log_time)
                    first_ns = (
                        record.log_time if first_ns is None else min(first_ns, record.log_time)
                    )
                elif isinstance(record, Metadata):
                    if record.name == OUTCOME_RECORD:
                        outcome = dict(record.metadata)
                    else:
                        writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time,
                        record.log_time,
                        record.name,
                        record.media_type,
                        record.data,
                    )
                elif isinstance(record, Footer):
                    complete = True
                good_offset = f.tell()
        except (McapError, struct.error, ValueError, EOFError) as err:
            stop_reason = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        bytes_read = size if complete else good_offset
    if writer is None:
        raise NotAnEpisodeError("no MCAP header could be read", path=src)
    final = dict(outcome or {"success": "unknown"})
    final["recovered"] = "true"
    if not complete:
        final["recovered_lost_bytes"] = str(size - bytes_read)
    for name, n in trimmed.items():
        final[f"recovered_trimmed.{name}"] = str(n)
    writer.add_metadata(OUTCOME_RECORD, final)
    writer.finish()
    return RecoveryReport(
        source=src,
        output=dst,
        complete=complete,
        kept=dict(kept),
        last_ns=last_ns,
        first_ns=first_ns or 0,
        trimmed=dict(trimmed),
        bytes_read=bytes_read,
        bytes_lost=size - bytes_read,
        stop_reason=stop_reason,
    )
