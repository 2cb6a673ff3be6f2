"""What a reader verifies before it trusts a file's indexes: pure checks over bytes.

An MCAP file carries its own integrity data; a mitas reader uses all of it (format 2):

* **Footer and summary** (:func:`check_footer`): the footer's summary offsets lie inside the file
  and the summary CRC (CRC-32 of the summary section and the footer up to the CRC) matches. The
  summary holds the chunk, metadata and attachment indexes and the statistics, so nothing a
  reader looks up through it can be altered unnoticed.
* **Chunk headers** (:func:`check_chunk_header`): each chunk index entry points at a chunk record
  whose header (length, time range, sizes, compression) agrees with the entry, and at message
  index records of the channels it names.
* **Chunk contents** (:func:`check_records`, once per chunk, when it is first read): the CRC-32 of
  the uncompressed records matches the chunk's, and the message indexes tile the records: every
  index entry points at a message record of its channel with its log time, and every message
  record is indexed once.

What lies outside the summary and the chunks (metadata and attachment records, the gaps
between records) is covered by the data-section CRC, which ``mitas validate`` checks (it reads the
whole file); attachments also carry their own CRC, checked whenever one is read. A CRC field of 0
means "not computed" (MCAP's rule) and is accepted only where mitas' own writer never writes 0
(files of other writers).

Every failure is an :class:`~mitas_data.errors.EpisodeError` naming the file, and the stream and
time where known.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
from isal.isal_zlib import crc32
from mcap.records import (
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Footer,
    McapRecord,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from ..errors import EpisodeError

MAGIC_LEN = 8
FOOTER = struct.Struct("<BQQQI")  # opcode 0x02, length 20, summary start, offset start, crc
FOOTER_OPCODE = 0x02
CHUNK_OPCODE = 0x06
MESSAGE_OPCODE = 0x05
MESSAGE_INDEX_OPCODE = 0x07
CHUNK_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start, end, size, crc, compression len
MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel, entries length


def check_footer(buf: memoryview | bytes, *, path: Path) -> tuple[int, int]:
    """The footer's (summary_start, summary_offset_start), after checking that they lie inside
    the file and that the summary CRC matches. ``buf`` is the whole file."""
    size = len(buf)
    at = size - MAGIC_LEN - FOOTER.size
    if at < MAGIC_LEN:
        raise EpisodeError("file is too short for an MCAP footer", path=path)
    opcode, length, start, offsets, crc = FOOTER.unpack_from(buf, at)
    if opcode != FOOTER_OPCODE or length != FOOTER.size - 9:
        raise EpisodeError("corrupt footer record", path=path, hint="try `mitas recover`")
    if start == 0:
        return 0, 0
    if not MAGIC_LEN < start <= at or not (offsets == 0 or start <= offsets <= at):
        raise EpisodeError(
            f"footer points outside the file (summary at byte {start}, offsets at {offsets})",
            path=path,
            hint="try `mitas recover`",
        )
    if crc != 0 and crc32(buf[start : at + FOOTER.size - 4]) != crc:
        raise EpisodeError(
            "summary section does not match its CRC (corrupt index or statistics)",
            path=path,
            hint="try `mitas recover` to rebuild the indexes from the data",
        )
    return start, offsets


def check_chunk_header(
    buf: memoryview | bytes, chunk: ChunkIndex, *, data_end: int, path: Path, stream: str | None
) -> int:
    """Check the chunk record that ``chunk`` (an index entry) points at; return its stored
    uncompressed CRC (0 = none)."""
    at, n = chunk.chunk_start_offset, chunk.chunk_length

    def bad(what: str) -> EpisodeError:
        return EpisodeError(
            f"chunk index disagrees with the chunk at byte {at}: {what}",
            path=path,
            stream=stream,
            time_ns=chunk.message_start_time,
            hint="try `mitas recover` to rebuild the indexes from the data",
        )

    if at < MAGIC_LEN or at + CHUNK_HEAD.size > data_end or at + n > data_end:
        raise bad("offset or length outside the data section")
    op, length, start, end, size, crc, name_len = CHUNK_HEAD.unpack_from(buf, at)
    if op != CHUNK_OPCODE:
        raise bad("no chunk record there")
    rec_at = at + CHUNK_HEAD.size + name_len
    if length + 9 != n or rec_at + 8 > at + n:
        raise bad("record length")
    name = bytes(buf[at + CHUNK_HEAD.size : rec_at]).decode("utf-8", "replace")
    (body,) = struct.unpack_from("<Q", buf, rec_at)
    if (start, end, size, name, body) != (
        chunk.message_start_time,
        chunk.message_end_time,
        chunk.uncompressed_size,
        chunk.compression,
        chunk.compressed_size,
    ):
        raise bad("time range, sizes or compression")
    if rec_at + 8 + body != at + n:
        raise bad("records length")
    for channel, off in chunk.message_index_offsets.items():
        if not at + n <= off <= data_end - MESSAGE_INDEX_HEAD.size:
            raise bad(f"message index of channel {channel} outside the data section")
        op, _length, ch, nbytes = MESSAGE_INDEX_HEAD.unpack_from(buf, off)
        if (
            op != MESSAGE_INDEX_OPCODE
            or ch != channel
            or nbytes % 16
            or off + 15 + nbytes > (data_end)
        ):
            raise bad(f"no message index of channel {channel} at byte {off}")
    return int(crc)


def check_records(
    records: memoryview | bytes,
    crc: int,
    index: dict[int, tuple[np.ndarray, np.ndarray]],
    *,
    path: Path,
    stream: str | None,
    time_ns: int,
) -> None:
    """Check one chunk's uncompressed ``records`` against its CRC (0 = none) and its message
    indexes ``{channel: (log times, offsets)}``: every entry points at a message record of its
    channel with its log time, and every message record of the chunk is indexed exactly once."""

    def bad(what: str) -> EpisodeError:
        return EpisodeError(
            f"chunk at {time_ns} ns: {what}",
            path=path,
            stream=stream,
            time_ns=time_ns,
            hint="the file is damaged; `mitas validate` lists every problem",
        )

    if crc != 0 and crc32(records) != crc:
        raise bad("records do not match the chunk's CRC")
    u8 = np.frombuffer(records, np.uint8)
    size = len(u8)
    if not index:
        raise bad("no message index")
    if len(index) == 1:  # one channel per chunk (mitas' writer): no merge needed
        ((channel, (times, offs)),) = index.items()
        chans: np.ndarray | int = channel
    else:
        offs = np.concatenate([o for _, o in index.values()])
        times = np.concatenate([t for t, _ in index.values()])
        chans = np.concatenate([np.full(len(o), c, np.int64) for c, (_, o) in index.items()])
    if len(offs) == 0:
        raise bad("empty message index")
    step = np.diff(offs)
    if np.any(step <= 0):  # not in file order: sort (several channels, other writers)
        order = np.argsort(offs, kind="stable")
        offs, times = offs[order], times[order]
        chans = chans[order] if isinstance(chans, np.ndarray) else chans
        step = np.diff(offs)
        if np.any(step <= 0):
            raise bad("message index lists a record twice")
    if offs[0] < 0 or offs[-1] + 31 > size:
        raise bad("message index entries outside the records")
    if np.any(u8[offs] != MESSAGE_OPCODE):
        raise bad("message index points at a record that is not a message")
    length = _gather(records, offs + 1, "<u8")
    if np.any(length < 22) or offs[-1] + 9 + length[-1] > size:
        raise bad("message record length outside the chunk")
    if np.any(_gather(records, offs + 9, "<u2") != chans):
        raise bad("message index points at a message of another channel")
    if np.any(_gather(records, offs + 15, "<u8") != times):
        raise bad("message index time differs from the message's log time")
    ends = offs + 9 + length
    if offs[0] == 0 and np.array_equal(ends[:-1], offs[1:]) and ends[-1] == size:
        return  # the messages tile the chunk (mitas' writer): nothing else is in it
    _walk(records, set(offs.tolist()), bad)


def _walk(
    records: memoryview | bytes, indexed: set[int], bad: Callable[[str], EpisodeError]
) -> None:
    """Slow path for chunks that hold other records too (other writers put schemas and
    channels in chunks): every message record must be indexed."""
    at, size = 0, len(records)
    found = 0
    while at < size:
        if at + 9 > size:
            raise bad("truncated record in chunk")
        op, length = struct.unpack_from("<BQ", records, at)
        if op == MESSAGE_OPCODE:
            if at not in indexed:
                raise bad(f"message at offset {at} is missing from the index")
            found += 1
        at += 9 + length
    if at != size or found != len(indexed):
        raise bad("records do not end at the chunk's end")


def _gather(buf: memoryview | bytes, at: np.ndarray, dtype: str) -> np.ndarray:
    """The little-endian unsigned int of ``dtype`` at each byte offset ``at`` of ``buf``, as
    int64: one gather through an overlapping, unaligned view with a stride of one byte."""
    width = np.dtype(dtype).itemsize
    n = len(buf) - width + 1
    view = np.ndarray((max(n, 0),), dtype=dtype, buffer=buf, strides=(1,))
    return view[at].astype(np.int64)


ATTACHMENT_OPCODE = 0x09


def check_attachment(buf: memoryview | bytes, index: AttachmentIndex, *, path: Path) -> None:
    """The attachment record an attachment index entry points at: its opcode, length and name
    agree with the entry, and its CRC (of everything between the length prefix and the CRC)
    matches."""
    at, n = index.offset, index.length
    if at < MAGIC_LEN or at + n > len(buf) or n < 9 + 4:
        raise EpisodeError(f"attachment {index.name!r} lies outside the file", path=path)
    op, length = struct.unpack_from("<BQ", buf, at)
    (crc,) = struct.unpack_from("<I", buf, at + n - 4)
    if op != ATTACHMENT_OPCODE or length + 9 != n:
        raise EpisodeError(f"no attachment record for {index.name!r} at byte {at}", path=path)
    if crc != 0 and crc32(buf[at + 9 : at + n - 4]) != crc:
        raise EpisodeError(f"attachment {index.name!r} does not match its CRC", path=path)
    (name_len,) = struct.unpack_from("<I", buf, at + 9 + 16)
    name = bytes(buf[at + 9 + 20 : at + 9 + 20 + name_len]).decode("utf-8", "replace")
    if name != index.name:
        raise EpisodeError(f"attachment index names {index.name!r}, the record {name!r}", path=path)


def parse_records(data: bytes, *, path: Path, what: str) -> list[McapRecord]:
    """The records in ``data`` (a copy of a slice of the file, so that no view of the file
    outlives an error), parsed in memory: a length field that points past the slice fails here
    instead of allocating or seeking beyond it."""
    out: list[McapRecord] = []
    try:
        stream = io.BytesIO(data)
        for record in StreamReader(stream, skip_magic=True, record_size_limit=len(data)).records:
            out.append(record)
            if isinstance(record, Footer) or stream.tell() == len(data):
                break
    except Exception as err:  # McapError, struct.error, EndOfFile, UnicodeDecodeError ...
        raise EpisodeError(
            f"corrupt {what}: {type(err).__name__}: {err}", path=path, hint="try `mitas recover`"
        ) from err
    return out


def parse_summary(buf: memoryview | bytes, start: int, *, path: Path) -> Summary:
    """The summary section that starts at byte ``start`` of the file ``buf`` (whose footer and
    CRC :func:`check_footer` has checked), up to and including the footer."""
    end = len(buf) - MAGIC_LEN
    summary = Summary()
    for record in parse_records(bytes(buf[start:end]), path=path, what="summary section"):
        if isinstance(record, Statistics):
            summary.statistics = record
        elif isinstance(record, Schema):
            summary.schemas[record.id] = record
        elif isinstance(record, Channel):
            summary.channels[record.id] = record
        elif isinstance(record, AttachmentIndex):
            summary.attachment_indexes.append(record)
        elif isinstance(record, ChunkIndex):
            summary.chunk_indexes.append(record)
        elif isinstance(record, MetadataIndex):
            summary.metadata_indexes.append(record)
    return summary


def read_indexed(
    buf: memoryview | bytes, index: MetadataIndex | AttachmentIndex, *, path: Path
) -> McapRecord:
    """The metadata or attachment record an index entry points at (an attachment's CRC and
    name checked first, :func:`check_attachment`)."""
    kind = "attachment" if isinstance(index, AttachmentIndex) else "metadata record"
    at, n = index.offset, index.length
    if isinstance(index, AttachmentIndex):
        check_attachment(buf, index, path=path)
    elif at < MAGIC_LEN or at + n > len(buf) or n < 9:
        raise EpisodeError(f"{kind} {index.name!r} lies outside the file", path=path)
    records = parse_records(bytes(buf[at : at + n]), path=path, what=f"{kind} {index.name!r}")
    if len(records) != 1 or getattr(records[0], "name", None) != index.name:
        raise EpisodeError(f"no {kind} {index.name!r} at byte {at}", path=path)
    return records[0]
