"""Salvage a truncated or killed recording into a valid, indexed episode file.

The writer flushes one chunk per stream about every second, so a killed recorder leaves a file
whose data section holds every chunk but the ones in progress. The records are read in file order
(chunk CRCs checked) up to the first incomplete or corrupt one, and schemas, channels, messages,
metadata and attachments are copied into a new file. Each stream keeps every message of its own
complete chunks, so the streams of a recovered file may end at different times (a kill mid-flush
leaves some streams a chunk longer than the others).

The format requires a common end in one case only: validity rule 6 (``SPEC.md``; the required
and event streams share at least :attr:`ValidationOptions.min_overlap` of the episode's span).
When a short recording's own ends break it, the streams that end last are trimmed to the latest
end that satisfies the rule, each by at most its last chunk; the messages left out are counted
in ``mitas.outcome`` as ``recovered_trimmed.<stream>``. An outcome record marks the copy
``recovered``.

The copy is checked with :func:`validate_episode` (:data:`RECOVERY_CHECK`: every check but the
rates and gaps, which are the recording's own and which ``mitas validate`` still reports) before
it is moved into place: when it is not a valid episode (a recording cut in its first second has
no chunk of some required stream), it is removed, the source is left untouched and an
:class:`EpisodeError` names what is missing.

Once the copy validates, the source is moved aside if it is unfinished (``*.mcap.partial``, or a
file that stops before its footer): renamed ``NAME.bak`` in its folder (``ep.mcap.partial`` →
``ep.mcap.partial.bak``; ``NAME.N.bak`` when that exists), a name ``mitas validate FOLDER`` does
not look at. Nothing is deleted; ``keep_source=True`` leaves the source where it is.
"""

from __future__ import annotations

import math
import os
import struct
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from .. import __version__
from ..errors import (
    EpisodeError,
    EpisodeWriteError,
    NotAnEpisodeError,
    OutputExistsError,
    UsageError,
)
from .reader import MCAP_MAGIC
from .spec import EVENT_STREAMS, OUTCOME_RECORD, PROFILE, REQUIRED_STREAMS, TOPIC_TO_STREAM
from .validate import Problem, ValidationOptions, validate_episode
from .writer import PARTIAL_SUFFIX

#: Suffix of a source moved aside after a successful recovery.
MOVED_SUFFIX = ".bak"
#: What a recovered file must pass: everything ``validate`` checks but rates and gaps (a recovery
#: cannot change them; a recording made under load is salvaged all the same).
RECOVERY_CHECK = ValidationOptions(
    rate_tolerance=math.inf, gap_periods=math.inf, min_gap_s=math.inf
)
_BROKEN = (McapError, struct.error, ValueError, EOFError, OverflowError, MemoryError)


@dataclass(frozen=True, slots=True)
class RecoveryReport:
    """What :func:`recover_episode` kept.

    Attributes:
        source, output: the broken file and the recovered one.
        complete: the source was intact (it had its footer); nothing was lost.
        kept: messages kept per stream.
        last_ns: last kept log time per stream, int ns; first_ns: the earliest kept.
        trimmed: salvaged messages left out per stream so that the streams overlap as validity
            rule 6 requires (only in recordings cut within their first seconds).
        bytes_read: bytes of the source that were salvaged; bytes_lost: the rest.
        stop_reason: why reading stopped (empty when the source was complete).
        moved_to: where the source was moved aside, None when it stayed in place.
        move_error: why moving it aside failed (the recovered file is valid all the same).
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
    moved_to: Path | None = None
    move_error: str = ""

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
    source: str | Path,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    keep_source: bool = False,
    check: ValidationOptions = RECOVERY_CHECK,
) -> RecoveryReport:
    """Copy every complete chunk of ``source`` into a valid episode at ``output``.

    The copy is written under a temporary name, validated, and only then moved into place; an
    unfinished source is then moved aside (module docstring) unless ``keep_source``. ``check``
    is what the copy must pass (its ``min_overlap`` also sets where streams are trimmed).

    Raises:
        EpisodeError: what is left is not a valid episode (nothing is written).
        UsageError: no such source file.
        NotAnEpisodeError: not MCAP, or MCAP of another profile.
        OutputExistsError: the output exists (without ``overwrite``).
        EpisodeWriteError: the output cannot be written.
    """
    src = Path(source)
    dst = Path(output) if output is not None else default_output(src)
    if not src.is_file():
        raise UsageError("no such episode file", path=src)
    if dst.resolve() == src.resolve():
        raise EpisodeWriteError("output would overwrite the source", path=dst)
    if dst.exists() and not overwrite:
        raise OutputExistsError("file exists", path=dst, hint="pass --overwrite to replace it")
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
        with out:
            report = _copy(src, out, dst, check.min_overlap)
        problems = validate_episode(tmp, options=check)
        if problems:
            raise _refusal(src, report, problems)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, dst)
    unfinished = src.name.endswith(PARTIAL_SUFFIX) or not report.complete
    if keep_source or not unfinished:
        return report
    try:
        moved = _move_aside(src)
    except OSError as err:
        return replace(report, move_error=f"{err.strerror or err}")
    return replace(report, moved_to=moved)


def _move_aside(src: Path) -> Path:
    """Rename ``src`` to ``NAME.bak`` (``NAME.N.bak`` when taken) in its folder; never replaces."""
    for n in range(1000):
        target = src.with_name(f"{src.name}{f'.{n}' if n else ''}{MOVED_SUFFIX}")
        if not target.exists():
            os.rename(src, target)
            return target
    raise OSError(f"{src.name}.N{MOVED_SUFFIX} are all taken")


def _refusal(src: Path, report: RecoveryReport, problems: list[Problem]) -> EpisodeError:
    """The one-line error for a salvage that is not a valid episode."""
    kept = sum(report.kept.values())
    what = "; ".join(_where(p) for p in problems[:4])
    if len(problems) > 4:
        what += f"; {len(problems) - 4} more problem(s)"
    if kept:
        lead = (
            f"what is left is not a valid episode ({kept} messages over {report.duration_s:.3f} s "
            f"of {', '.join(sorted(report.kept))})"
        )
    else:
        lead = f"nothing to recover: no complete chunk in the first {report.bytes_read} bytes"
    return EpisodeError(
        f"{lead}: {what}",
        path=src,
        hint="nothing was written and the source is untouched (the writer flushes a chunk per "
        "stream about every second, so a recording cut in its first second holds none)",
    )


def _where(p: Problem) -> str:
    where = [f"stream {p.stream}"] if p.stream else []
    if p.time_s is not None:
        where.append(f"at {p.time_s:.3f} s")
    return f"{', '.join(where)}: {p.message}" if where else p.message


def _stream_of(channel: Channel) -> str:
    """The mitas stream a channel carries (its topic when it is not one of ours)."""
    return channel.metadata.get("mitas.stream", TOPIC_TO_STREAM.get(channel.topic, channel.topic))


class _Salvage:
    """The records of a file in order, up to the first incomplete or corrupt one.

    Attributes, set while reading: complete (the footer was read), bytes_read (end of the last
    whole top-level record), stop_reason (why reading stopped early).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.complete = False
        self.bytes_read = 0
        self.stop_reason = ""

    def records(self) -> Iterator[tuple[Any, int]]:
        """(record, unit): top-level records and the records inside each chunk (CRC checked);
        ``unit`` numbers the top-level record a record came from."""
        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            reader = StreamReader(
                f, emit_chunks=True, validate_crcs=True, record_size_limit=max(size, 1)
            )
            unit = 0
            try:
                for record in reader.records:
                    if isinstance(record, Chunk):
                        for inner in breakup_chunk(record, validate_crc=True):
                            yield inner, unit
                    else:
                        yield record, unit
                    if isinstance(record, Footer):
                        self.complete = True
                    self.bytes_read = f.tell()
                    unit += 1
            except _BROKEN as err:
                name = type(err).__name__
                self.stop_reason = f"{name}: {err}" if str(err) else name
        if self.complete:
            self.bytes_read = size


@dataclass(slots=True)
class _Span:
    """A stream's salvaged log times: first, last, count; ``unit`` is the chunk of its last
    message and ``before`` its last log time before that chunk (``first - 1`` if none)."""

    first: int
    last: int
    count: int = 1
    unit: int = -1
    before: int = 0


def _spans(src: Path) -> tuple[dict[str, _Span], bool]:
    """Salvaged log-time span per stream, and whether the file is complete."""
    salvage = _Salvage(src)
    streams: dict[int, str] = {}
    spans: dict[str, _Span] = {}
    for record, unit in salvage.records():
        if isinstance(record, Channel):
            streams.setdefault(record.id, _stream_of(record))
        elif isinstance(record, Message) and record.channel_id in streams:
            t = record.log_time
            span = spans.get(streams[record.channel_id])
            if span is None:
                spans[streams[record.channel_id]] = _Span(t, t, 1, unit, t - 1)
                continue
            if unit != span.unit:
                span.unit, span.before = unit, span.last
            span.first, span.last = min(span.first, t), max(span.last, t)
            span.count += 1
    return spans, salvage.complete


def _cuts(spans: dict[str, _Span], need: float) -> dict[str, int]:
    """Log time to end each stream at so that the streams share ``need`` of the span (validity
    rule 6); empty when they do already, or when more than a stream's last chunk would go."""
    judged = {n: s for n, s in spans.items() if n in REQUIRED_STREAMS or n in EVENT_STREAMS}
    if len(judged) < 2:
        return {}
    start = min(s.first for s in judged.values())
    union = max(s.last for s in judged.values()) - start
    hi = min(s.last for s in judged.values())
    shared = max(0, hi - max(s.first for s in judged.values()))
    if union <= 0 or shared >= need * union:
        return {}
    end = start + int(shared / need)
    cuts = {n: end for n, s in judged.items() if s.last > end}
    if end < hi or any(end < judged[n].before for n in cuts):
        return {}  # not the cut's doing (a late start, a stopped sensor): left to validate
    return cuts


def _copy(src: Path, out: IO[bytes], dst: Path, min_overlap: float) -> RecoveryReport:
    spans, intact = _spans(src)
    cuts = {} if intact else _cuts(spans, min_overlap)
    trimmed: dict[str, int] = defaultdict(int)
    writer: McapWriter | None = None
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    streams: dict[int, str] = {}
    kept: dict[str, int] = defaultdict(int)
    last_ns: dict[str, int] = {}
    first_ns: int | None = None
    outcome: dict[str, str] | None = None
    salvage = _Salvage(src)
    for record, _unit in salvage.records():
        if isinstance(record, Header):
            if record.profile != PROFILE:
                raise NotAnEpisodeError(
                    f"MCAP profile is {record.profile!r}, not {PROFILE!r}", path=src
                )
            writer = McapWriter(out, compression=CompressionType.ZSTD, enable_data_crcs=True)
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
            name = streams[record.channel_id]
            if name in cuts and record.log_time > cuts[name]:
                trimmed[name] += 1
                continue
            writer.add_message(
                channel_id=channel_ids[record.channel_id],
                log_time=record.log_time,
                data=record.data,
                publish_time=record.publish_time,
                sequence=record.sequence,
            )
            kept[name] += 1
            last_ns[name] = max(last_ns.get(name, 0), record.log_time)
            first_ns = record.log_time if first_ns is None else min(first_ns, record.log_time)
        elif isinstance(record, Metadata):
            if record.name == OUTCOME_RECORD:
                outcome = dict(record.metadata)
            else:
                writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
    if writer is None:
        raise NotAnEpisodeError("no MCAP header could be read", path=src)
    size = src.stat().st_size
    final = dict(outcome or {"success": "unknown"})
    final["recovered"] = "true"
    if not salvage.complete:
        final["recovered_lost_bytes"] = str(size - salvage.bytes_read)
    for name, n in trimmed.items():
        final[f"recovered_trimmed.{name}"] = str(n)
    writer.add_metadata(OUTCOME_RECORD, final)
    writer.finish()
    return RecoveryReport(
        source=src,
        output=dst,
        complete=salvage.complete,
        kept=dict(kept),
        last_ns=last_ns,
        first_ns=first_ns or 0,
        trimmed=dict(trimmed),
        bytes_read=salvage.bytes_read,
        bytes_lost=size - salvage.bytes_read,
        stop_reason=salvage.stop_reason,
    )
