"""Direct access to one stream's messages through the file's chunk and message indexes.

mcap's generic reader parses every record of every chunk it touches in Python and merges them
through a heap; with one chunk per stream (see the writer) a stream's messages can instead be
sliced straight out of a memory map (uncompressed chunks) or one decompressed buffer (lz4, zstd)
at the offsets the message indexes give. Payloads are returned as zero-copy memoryviews.

Record layouts (MCAP spec): Chunk = opcode u8, length u64, message_start_time u64,
message_end_time u64, uncompressed_size u64, uncompressed_crc u32, compression (u32 length +
bytes), records (u64 length + bytes); Message = opcode u8, length u64, channel_id u16,
sequence u32, log_time u64, publish_time u64, data.
"""

from __future__ import annotations

import mmap
import os
import struct
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import IO, NamedTuple

import numpy as np
from isal.isal_zlib import crc32
from mcap.records import ChunkIndex
from mcap.summary import Summary

from ..errors import EpisodeError
from .integrity import check_chunk_header, check_records

_MESSAGE_INDEX = 0x07
_CHUNK = 0x06
_MESSAGE = 0x05
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish


class RawMessage(NamedTuple):
    """One message: log and publish time (ns), sequence, and its payload (zero-copy view)."""

    log_time: int
    publish_time: int
    sequence: int
    data: memoryview


class ChunkAccess:
    """Chunk and message-index reads over a memory map of the file, verified
    (:mod:`.integrity`): every chunk header against its index entry when opened, and each
    chunk's records against their CRC and message indexes the first time they are read.

    The CRC-32 of the uncompressed chunks a read will touch runs in one background thread
    (:meth:`prefetch`, started by :meth:`select`): isal's CRC releases the GIL, so it runs
    beside the decoding of the chunks before; :meth:`records` waits for a chunk's CRC before it
    returns the chunk.

    Args:
        f: the open file; summary: its (CRC-checked) summary; data_end: where the summary
        starts; path: for errors; streams: stream name of each channel id (for errors).
    """

    def __init__(
        self,
        f: IO[bytes],
        summary: Summary,
        *,
        data_end: int,
        path: Path,
        streams: Mapping[int, str],
    ) -> None:
        self._map = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        self._view = memoryview(self._map)
        self._summary = summary
        self._cached: tuple[int, memoryview] | None = None
        self._path, self._streams = path, dict(streams)
        self._crc: dict[int, int] = {}  # chunk offset -> stored uncompressed CRC
        for chunk in summary.chunk_indexes:
            self._crc[chunk.chunk_start_offset] = check_chunk_header(
                self._view, chunk, data_end=data_end, path=path, stream=self._stream_of(chunk)
            )
        self._verified: set[int] = set()
        self._pool: ThreadPoolExecutor | None = None
        self._pool_pid = 0
        self._pending: dict[int, Future[int]] = {}  # chunk offset -> CRC of its records

    @property
    def view(self) -> memoryview:
        """The whole file (read-only, zero-copy)."""
        return self._view

    def _stream_of(self, chunk: ChunkIndex) -> str | None:
        names = [self._streams.get(c) for c in chunk.message_index_offsets]
        return names[0] if len(names) == 1 else None

    def close(self) -> None:
        self._cached = None
        for future in self._pending.values():
            future.cancel()
        if self._pool is not None and self._pool_pid == os.getpid():
            self._pool.shutdown(wait=True)  # no CRC may still read the map
        self._pool, self._pending = None, {}
        try:
            self._view.release()
            self._map.close()
        except BufferError:  # a caller still holds a payload view: the map goes with it
            pass

    def message_index(self, offset: int) -> tuple[np.ndarray, np.ndarray]:
        """(log times, record offsets) of a message index record, int64 each."""
        opcode, _length, _channel, nbytes = struct.unpack_from("<BQHI", self._map, offset)
        if opcode != _MESSAGE_INDEX:
            raise EpisodeError(f"corrupt message index at byte {offset}", path=self._path)
        pairs = np.frombuffer(self._map, "<u8", count=nbytes // 8, offset=offset + 15).reshape(
            -1, 2
        )
        return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)

    def _span(self, chunk: ChunkIndex) -> tuple[int, int]:
        """(first byte, length) of a chunk's stored records (header checked when opened)."""
        at = chunk.chunk_start_offset
        (clen,) = struct.unpack_from("<I", self._map, at + 9 + 28)
        rec_at = at + 9 + 28 + 4 + clen
        (rlen,) = struct.unpack_from("<Q", self._map, rec_at)
        return rec_at + 8, int(rlen)

    def _crc_of(self, start: int, n: int) -> int:
        part = self._view[start : start + n]
        try:
            return int(crc32(part))
        finally:
            part.release()

    def prefetch(self, chunks: Iterable[ChunkIndex]) -> None:
        """Start the CRC-32 of these chunks' records (uncompressed ones not yet verified) in
        the background thread, in this order."""
        if self._pool is not None and self._pool_pid != os.getpid():  # forked: a new thread
            self._pool, self._pending = None, {}
        for chunk in chunks:
            at = chunk.chunk_start_offset
            if chunk.compression or at in self._verified or at in self._pending:
                continue
            if self._crc[at] == 0:
                continue
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="mitas-crc")
                self._pool_pid = os.getpid()
            self._pending[at] = self._pool.submit(self._crc_of, *self._span(chunk))

    def records(self, chunk: ChunkIndex) -> memoryview:
        """The chunk's uncompressed records (a view into the map when stored uncompressed)."""
        if self._cached is not None and self._cached[0] == chunk.chunk_start_offset:
            return self._cached[1]
        at = chunk.chunk_start_offset
        if self._map[at] != _CHUNK:
            raise EpisodeError(f"no chunk record at byte {at}", path=self._path)
        start, rlen = self._span(chunk)
        data = self._view[start : start + rlen]
        out = self._decompress(chunk, data)
        if at not in self._verified:
            crc = self._crc[at]
            pending = self._pending.pop(at, None)
            if pending is not None and pending.result() == crc:
                crc = 0  # verified beside the decoding; a mismatch is reported below
            index = {ch: self.message_index(off) for ch, off in chunk.message_index_offsets.items()}
            check_records(
                out,
                crc,
                index,
                path=self._path,
                stream=self._stream_of(chunk),
                time_ns=chunk.message_start_time,
            )
            self._verified.add(at)
        self._cached = (chunk.chunk_start_offset, out)
        return out

    def check_index(self, chunk: ChunkIndex) -> None:
        """The message indexes of an uncompressed chunk against its records, without the CRC
        (compressed chunks are checked when read)."""
        if chunk.compression != "" or chunk.chunk_start_offset in self._verified:
            return
        at = chunk.chunk_start_offset
        (clen,) = struct.unpack_from("<I", self._map, at + 9 + 28)
        rec_at = at + 9 + 28 + 4 + clen
        (rlen,) = struct.unpack_from("<Q", self._map, rec_at)
        index = {ch: self.message_index(off) for ch, off in chunk.message_index_offsets.items()}
        check_records(
            self._view[rec_at + 8 : rec_at + 8 + rlen],
            0,
            index,
            path=self._path,
            stream=self._stream_of(chunk),
            time_ns=chunk.message_start_time,
        )

    def _decompress(self, chunk: ChunkIndex, data: memoryview) -> memoryview:
        """The chunk's uncompressed records; a damaged body is an error naming the chunk."""
        kind = chunk.compression
        try:
            if kind == "":
                out = data
            elif kind == "zstd":
                import zstandard

                out = memoryview(
                    zstandard.ZstdDecompressor().decompress(
                        data, max_output_size=chunk.uncompressed_size
                    )
                )
            elif kind == "lz4":
                import lz4.frame

                out = memoryview(lz4.frame.decompress(data))
            else:
                raise EpisodeError(f"unsupported chunk compression {kind!r}", path=self._path)
        except EpisodeError:
            raise
        except Exception as err:  # lz4: RuntimeError; zstandard: ZstdError
            raise EpisodeError(
                f"chunk does not decompress ({kind}): {err}",
                path=self._path,
                stream=self._stream_of(chunk),
                time_ns=chunk.message_start_time,
            ) from err
        if len(out) != chunk.uncompressed_size:
            raise EpisodeError(
                f"chunk decompresses to {len(out)} bytes, its index says {chunk.uncompressed_size}",
                path=self._path,
                stream=self._stream_of(chunk),
                time_ns=chunk.message_start_time,
            )
        return out

    def select(
        self, channel_id: int, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(log times, chunk numbers, record offsets) of the channel's messages with log time in
        [start_ns, end_ns), sorted by log time (ties in file order)."""
        picks: list[tuple[np.ndarray, np.ndarray, int]] = []
        for k, chunk in enumerate(self._summary.chunk_indexes):
            off = chunk.message_index_offsets.get(channel_id)
            if off is None:
                continue
            if start_ns is not None and chunk.message_end_time < start_ns:
                continue
            if end_ns is not None and chunk.message_start_time >= end_ns:
                continue
            times, offsets = self.message_index(off)
            keep = np.ones(len(times), bool)
            if start_ns is not None:
                keep &= times >= start_ns
            if end_ns is not None:
                keep &= times < end_ns
            picks.append((times[keep], offsets[keep], k))
        self.prefetch(self._summary.chunk_indexes[k] for t, _, k in picks if len(t))
        if not picks:
            empty = np.zeros(0, np.int64)
            return empty, empty, empty
        times = np.concatenate([p[0] for p in picks])
        offsets = np.concatenate([p[1] for p in picks])
        chunks = np.concatenate([np.full(len(p[0]), p[2], np.int64) for p in picks])
        order = np.lexsort((offsets, chunks, times))
        return times[order], chunks[order], offsets[order]

    def messages(
        self, channel_id: int, *, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        """The channel's messages with log time in [start_ns, end_ns), in log-time order."""
        _, chunks, offsets = self.select(channel_id, start_ns=start_ns, end_ns=end_ns)
        for i in range(len(offsets)):
            buf = self.records(self._summary.chunk_indexes[int(chunks[i])])
            o = int(offsets[i])
            opcode, length, channel, seq, log, pub = _MSG_HEAD.unpack_from(buf, o)
            if opcode != _MESSAGE or channel != channel_id:
                raise EpisodeError(
                    f"message index points at a foreign record (offset {o})",
                    path=self._path,
                    stream=self._streams.get(channel_id),
                    time_ns=int(self._summary.chunk_indexes[int(chunks[i])].message_start_time),
                )
            yield RawMessage(log, pub, seq, buf[o + 31 : o + 9 + length])


def gather_u64(u8: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Little-endian u64 at each byte offset ``at`` of a uint8 buffer, vectorised."""
    return u8[at[:, None] + np.arange(8)].view("<u8").reshape(-1).astype(np.int64)
