"""Integrity end to end: every reader verifies what it reads (chunk CRCs, summary CRC, indexes
against the records they point to), the writer fills the data-section CRC, ``validate --quick``
checks the structure, and event reads are exact whatever the log-time lag."""

from __future__ import annotations

import struct
import zlib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.records import DataEnd
from mcap.stream_reader import StreamReader

from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, EpisodeReader, EpisodeWriter, SensorInfo
from mitas_data.episode.codec import MAX_EVENT_LOG_LAG_NS, bounded_log_time
from mitas_data.episode.validate import ValidationOptions, validate_episode
from mitas_data.errors import EpisodeError, EpisodeWriteError

from . import fuzz
from .conftest import T0, Written, rewrite

MS = 1_000_000
QUICK = ValidationOptions(decode=False)


def _records(data: bytes, opcode: int) -> list[tuple[int, int]]:
    """(offset, length) of the top-level records with ``opcode``."""
    return [(at, n) for at, op, n in fuzz.layout(data).records if op == opcode]


def _copy(src: Path, dst: Path, edit: Any) -> Path:
    buf = bytearray(src.read_bytes())
    edit(buf)
    dst.write_bytes(bytes(buf))
    return dst


def test_writer_fills_the_data_section_crc(good_episode: Written) -> None:
    with open(good_episode.path, "rb") as f:  # the mcap library's reader checks every CRC
        records = list(StreamReader(f, validate_crcs=True).records)
    (end,) = [r for r in records if isinstance(r, DataEnd)]
    assert end.data_section_crc != 0


def test_metadata_is_covered_by_the_data_section_crc(tmp_path: Path, good_episode: Written) -> None:
    data = good_episode.path.read_bytes()
    at, n = _records(data, 0x0C)[0]

    def edit(buf: bytearray) -> None:
        buf[at + 9 + n - 1] ^= 0x01  # last byte of the first metadata record's last value

    bad = _copy(good_episode.path, tmp_path / "meta.mcap", edit)
    problems = validate_episode(bad)
    assert problems and any("data section" in p.message for p in problems), problems


def _uncompressed_chunk(path: Path, stream: str) -> tuple[int, int, int]:
    """(chunk offset, first log time, channel id) of an uncompressed chunk of ``stream``."""
    with EpisodeReader(path) as r:
        cid = r.channel_id(stream)
        for c in r.summary.chunk_indexes:
            if c.compression == "" and list(c.message_index_offsets) == [cid]:
                return c.chunk_start_offset, c.message_start_time, cid
    raise LookupError(stream)


def test_every_reader_checks_chunk_crcs(tmp_path: Path, good_episode: Written) -> None:
    at, t0, _ = _uncompressed_chunk(good_episode.path, "gelsight")
    n = struct.unpack_from("<Q", good_episode.path.read_bytes(), at + 1)[0]

    def edit(buf: bytearray) -> None:
        buf[at + 9 + n - 1] ^= 0xFF  # last payload byte of the chunk's last message

    bad = _copy(good_episode.path, tmp_path / "flip.mcap", edit)
    with EpisodeReader(bad) as r, pytest.raises(EpisodeError, match="CRC") as err:
        r.read_images("gelsight")
    assert (err.value.path, err.value.stream, err.value.time_ns) == (bad, "gelsight", t0)
    with EpisodeReader(bad) as r:  # other streams stay readable
        assert len(r.read_images("wrist")[0]) == len(good_episode.times["wrist"])
    (problem,) = validate_episode(bad)
    assert "CRC" in problem.message and problem.stream == "gelsight" and problem.time_s is not None


def test_summary_crc_is_checked_when_opening(tmp_path: Path, good_episode: Written) -> None:
    data = good_episode.path.read_bytes()
    start = fuzz.layout(data).summary_start

    def edit(buf: bytearray) -> None:
        buf[start + 20] ^= 0x10

    bad = _copy(good_episode.path, tmp_path / "summary.mcap", edit)
    with pytest.raises(EpisodeError, match="summary") as err:
        EpisodeReader(bad)
    assert err.value.path == bad
    assert validate_episode(bad, options=QUICK)


def _recrc_summary(buf: bytearray) -> None:
    lay = fuzz.layout(bytes(buf))
    crc = zlib.crc32(bytes(buf[lay.summary_start : lay.footer_at + 25]))
    struct.pack_into("<I", buf, lay.footer_at + 25, crc)


def test_quick_checks_the_message_indexes(tmp_path: Path, good_episode: Written) -> None:
    """An index entry pointed at the next message passes every CRC (indexes have none): the
    reader and ``validate --quick`` compare the indexes with the records they point to."""
    _, t0, cid = _uncompressed_chunk(good_episode.path, "gelsight")
    data = good_episode.path.read_bytes()
    (entry,) = [
        e
        for e in fuzz.layout(data).index_entries
        if struct.unpack_from("<QQ", data, e)[0] == t0
        and struct.unpack_from("<BQH", data, e - 15)[2] == cid
    ][:1]

    def edit(buf: bytearray) -> None:
        buf[entry + 8 : entry + 16] = data[entry + 24 : entry + 32]

    bad = _copy(good_episode.path, tmp_path / "index.mcap", edit)
    problems = validate_episode(bad, options=QUICK)
    assert problems and problems[0].stream == "gelsight", problems
    with EpisodeReader(bad) as r, pytest.raises(EpisodeError) as err:
        r.read_images("gelsight")
    assert (err.value.path, err.value.stream) == (bad, "gelsight")


def test_quick_checks_statistics_and_attachments(tmp_path: Path, good_episode: Written) -> None:
    data = good_episode.path.read_bytes()
    lay = fuzz.layout(data)
    (stats_at, _), *_ = [(at, n) for at, op, n in lay.records if op == 0x0B]
    att_at, att_n = _records(data, 0x09)[0]

    def more_messages(buf: bytearray) -> None:  # the first channel's message count
        at = stats_at + 9 + 42 + 4 + 2  # record head, fixed fields, map length, channel id
        struct.pack_into("<Q", buf, at, struct.unpack_from("<Q", buf, at)[0] + 1)
        _recrc_summary(buf)

    def flip_attachment(buf: bytearray) -> None:
        buf[att_at + 9 + att_n - 5] ^= 0x01  # last data byte, before the attachment's CRC

    for name, edit in (("stats", more_messages), ("attachment", flip_attachment)):
        bad = _copy(good_episode.path, tmp_path / f"{name}.mcap", edit)
        problems = validate_episode(bad, options=QUICK)
        assert problems, name
        assert all(p.path == bad for p in problems)


def _write(path: Path, lag_ns: int, *, seed: int = 0, duration_s: float = 1.5) -> np.ndarray:
    """An episode of 1 ms Evetac packets logged ``lag_ns`` after their stamp (with every other
    required stream); returns every event written."""
    rng = np.random.default_rng(seed)
    sensors = {
        "wrist": SensorInfo("rgb", "sn", 64, 48, 25.0),
        "gelsight": SensorInfo("gs", "sn", 40, 30, 25.0),
        "evetac": SensorInfo("dvs", "sn", 40, 30, 1000.0),
    }
    info = EpisodeInfo(task="lag", episode_index=0, operator="t", robot="sim", rig="t")
    written = []
    plan = sorted(
        [(T0 + k * MS, "evetac") for k in range(int(duration_s * 1000))]
        + [
            (T0 + k * 40 * MS, s)
            for k in range(int(duration_s * 25))
            for s in ("wrist", "gelsight")
        ]
        + [(T0 + (k * 10**9) // 15, "action") for k in range(int(duration_s * 15))]
    )
    lags = {"evetac": lag_ns, "wrist": 30 * MS, "gelsight": 20 * MS, "action": 0}
    with EpisodeWriter(path, info=info, sensors=sensors, overwrite=True) as w:
        for pub, s in sorted(plan, key=lambda p: (p[0] + lags[p[1]], p[1])):
            t = pub + lags[s]
            if s == "evetac":
                ev = np.zeros(int(rng.integers(0, 6)), EVENT_DTYPE)
                ev["t"] = pub + np.sort(rng.integers(0, MS, len(ev)))
                ev["x"], ev["y"] = rng.integers(0, 40, len(ev)), rng.integers(0, 30, len(ev))
                ev["p"] = rng.integers(0, 2, len(ev))
                w.write_events(t, ev, publish_ns=pub)
                written.append(ev)
            elif s == "action":
                w.write_action(t, np.zeros(4), publish_ns=pub)
            else:
                w.write_image(
                    s,
                    t,
                    np.zeros((30, 40, 3) if s == "gelsight" else (48, 64, 3), np.uint8),
                    publish_ns=pub,
                )
    return np.concatenate(written)


@pytest.mark.parametrize("lag_ms", [0, 5, 120, 499])
def test_read_events_is_exact_whatever_the_log_lag(tmp_path: Path, lag_ms: int) -> None:
    truth = _write(tmp_path / "ep.mcap", lag_ms * MS)
    rng = np.random.default_rng(lag_ms)
    with EpisodeReader(tmp_path / "ep.mcap") as r:
        np.testing.assert_array_equal(r.read_events(), truth)
        for _ in range(40):
            start = T0 + int(rng.integers(-50, 1500)) * MS + int(rng.integers(0, MS))
            end = start + int(rng.integers(1, 200)) * MS // 3
            want = truth[(truth["t"] >= start) & (truth["t"] < end)]
            np.testing.assert_array_equal(r.read_events(start_ns=start, end_ns=end), want)
    # within the bound: validate does not flag the lag (the file lacks other required streams)
    assert not [p for p in validate_episode(tmp_path / "ep.mcap") if "stamp" in p.message]


def test_event_log_lag_is_bounded(tmp_path: Path, good_episode: Written) -> None:
    with pytest.raises(EpisodeWriteError, match="500 ms") as err:
        _write(tmp_path / "late.mcap", MAX_EVENT_LOG_LAG_NS + MS)
    assert err.value.stream == "evetac"
    assert bounded_log_time(T0 + 900 * MS, T0) == T0 + MAX_EVENT_LOG_LAG_NS
    assert bounded_log_time(T0 - 900 * MS, T0) == T0 - MAX_EVENT_LOG_LAG_NS
    assert bounded_log_time(T0 + 3 * MS, T0) == T0 + 3 * MS

    def late(stream: str, msg: Any) -> Any:  # a foreign writer's file beyond the bound
        return replace(msg, log_time=msg.log_time + 600 * MS) if stream == "evetac" else msg

    foreign = rewrite(good_episode.path, tmp_path / "foreign.mcap", message=late)
    problems = [p for p in validate_episode(foreign) if p.stream == "evetac"]
    assert problems and "500 ms" in problems[0].message and problems[0].time_s is not None
