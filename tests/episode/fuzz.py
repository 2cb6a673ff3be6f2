"""Seeded mutation fuzzing of episode files: the mutation kernels, the oracle, the campaign.

Every mutant is a valid episode damaged one way (:data:`KINDS`), drawn from ``(seed, index)``
alone so any mutant can be rebuilt from its number. Each mutant is run through what ``mitas
validate FILE`` and ``mitas info FILE --json`` call (in-process, under a per-mutant time limit),
then decoded in full with :class:`EpisodeReader` and compared with the original (the oracle).

Outcomes (:class:`Outcome`):

* **traceback**: an exception other than a ``MitasError`` escaped validate, info or the reader
  (a clear refusal is a ``MitasError``; ``validate`` returning problems is a refusal too);
* **hang**: the mutant took longer than the time limit (or its worker died);
* **accepted_differing**: validate found no problem, yet what the reader decodes differs from
  the original (or the reader refuses it): a corrupt file accepted;
* **accepted_identical**: validate accepted it and it decodes exactly as the original;
* **rejected**: validate reported a problem;
* **opened_differing** (counted beside the above): the reader opened and decoded the mutant
  without an error, but got different content: what ``info``, ``windows`` and training see.

Run a campaign with :func:`run_campaign` (``bench/fuzz.py`` is its command line).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import resource
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, EpisodeReader, EpisodeWriter, SensorInfo
from mitas_data.episode.summary import summarize_episode
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import MitasError

ROOT = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000
MAGIC = 8
#: Mutation kinds: the issue's six, and two aimed at the indexes.
KINDS = (
    "flip",  # 1–8 bit flips anywhere
    "zero",  # a zeroed run of 1 B – 4 KiB
    "truncate",  # the file cut anywhere
    "duplicate",  # a slice of 1 B – 4 KiB inserted again (next to itself or elsewhere)
    "inflate",  # a length or offset field (record, chunk, index, footer) made huge
    "summary",  # flips, zeroed runs, inflated fields or a duplicate inside summary + footer
    "summary_recrc",  # an in-place summary mutation with the summary CRC recomputed (crafted)
    "index",  # a message-index entry flipped, or pointed at the next message
)


# --- corpus ------------------------------------------------------------------------------------

SIZES = {"wrist": (24, 32), "gelsight": (30, 40), "evetac": (30, 40), "evetac_frames": (30, 40)}
RATES = {"wrist": 25, "gelsight": 25, "evetac": 1000, "evetac_frames": 200, "ee_pose": 15}
RATES |= {"action": 15, "gripper": 15}
#: Receive (log) time minus sensor (publish) time per stream, as on a real rig.
LAG_NS = {"wrist": 31_000_000, "gelsight": 18_000_000, "evetac": 5_000_000, "ee_pose": 2_000_000}
LAG_NS |= {"action": 1_000_000, "evetac_frames": 7_000_000, "gripper": 3_000_000}


def write_lagged(
    path: Path,
    *,
    duration_s: float,
    seed: int = 0,
    lag: bool = True,
    compression: dict[str, str] | None = None,
) -> Path:
    """A small episode of every stream whose log times lag the sensors' own (publish) times by
    :data:`LAG_NS` (``lag=False``: equal), with both reference attachments."""
    rng = np.random.default_rng(seed)
    sensors = {
        s: SensorInfo(f"model-{s}", "sn", SIZES.get(s, (0, 0))[1], SIZES.get(s, (0, 0))[0], r)
        for s, r in RATES.items()
    }
    info = EpisodeInfo(task="lagged", episode_index=1, operator="test", robot="sim", rig="test")
    plan = sorted(
        (T0 + round(i * 1e9 / r), s) for s, r in RATES.items() for i in range(int(duration_s * r))
    )
    with EpisodeWriter(
        path, info=info, sensors=sensors, calibration={"gelsight.mm_per_px": "0.06"},
        compression=compression, overwrite=True,
    ) as w:  # fmt: skip
        w.add_reference("gelsight", rng.integers(0, 256, (*SIZES["gelsight"], 3), np.uint8))
        w.add_reference("evetac", rng.integers(0, 256, SIZES["evetac"], np.uint8))
        for pub, s in plan:
            t = pub + (LAG_NS[s] if lag else 0)
            if s in ("wrist", "gelsight"):
                w.write_image(s, t, rng.integers(0, 256, (*SIZES[s], 3), np.uint8), publish_ns=pub)
            elif s == "evetac_frames":
                w.write_image(s, t, rng.integers(0, 256, SIZES[s], np.uint8), publish_ns=pub)
            elif s == "evetac":
                ev = np.zeros(int(rng.integers(0, 12)), EVENT_DTYPE)
                ev["t"] = pub + np.sort(rng.integers(0, 1_000_000, len(ev)))
                ev["x"], ev["y"] = rng.integers(0, 40, len(ev)), rng.integers(0, 30, len(ev))
                ev["p"] = rng.integers(0, 2, len(ev))
                w.write_events(t, ev, publish_ns=pub)
            elif s == "ee_pose":
                w.write_pose(t, position_m=rng.normal(size=3), yaw_rad=0.1, publish_ns=pub)
            elif s == "action":
                w.write_action(t, rng.normal(size=4) * 0.01, publish_ns=pub)
            else:
                w.write_gripper(t, width_m=0.04, force_n=float(rng.uniform(0, 9)), publish_ns=pub)
        w.set_outcome(success=True)
    return path


def build_corpus(folder: Path) -> list[Path]:
    """The originals: lagged log times with the default compression (lz4 event frames), and
    log = publish time with zstd and lz4 chunks. About 0.5 MB each, three flushes."""
    folder.mkdir(parents=True, exist_ok=True)
    return [
        write_lagged(folder / "lagged.mcap", duration_s=2.5, seed=1),
        write_lagged(
            folder / "zstd.mcap",
            duration_s=2.5,
            seed=2,
            lag=False,
            compression={"gelsight": "zstd", "ee_pose": "zstd", "evetac": "lz4"},
        ),
    ]


# --- file layout and mutation kernels ----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Layout:
    """Where things are in an MCAP file.

    Attributes:
        records: top-level (offset, opcode, length).
        summary_start: first byte of the summary section (from the footer; 0 if none).
        footer_at: offset of the footer record.
        fields: (offset, width, group) of every length and offset field found; groups:
            ``record`` (top-level record lengths), ``chunk`` (sizes inside chunks, the lengths of
            the messages in uncompressed ones), ``index`` (message indexes: byte length, entry
            offsets), ``summary`` (chunk/attachment/metadata indexes, summary offsets, footer).
        index_entries: offset of every message-index entry (16 bytes: log time, offset).
    """

    records: list[tuple[int, int, int]]
    summary_start: int
    footer_at: int
    fields: list[tuple[int, int, str]]
    index_entries: list[int]


def layout(data: bytes) -> Layout:
    """Walk the top-level records of a valid file (and the records of uncompressed chunks)."""
    records: list[tuple[int, int, int]] = []
    fields: list[tuple[int, int, str]] = []
    entries: list[int] = []
    at = MAGIC
    footer_at = len(data) - MAGIC - 29
    while at + 9 <= len(data) - MAGIC:
        op, n = struct.unpack_from("<BQ", data, at)
        records.append((at, op, n))
        body = at + 9
        fields.append((at + 1, 8, "record"))
        if op == 0x06:  # chunk: sizes, compression name, records (and the messages inside)
            (clen,) = struct.unpack_from("<I", data, body + 28)
            fields += [
                (body + 16, 8, "chunk"),
                (body + 28, 4, "chunk"),
                (body + 32 + clen, 8, "chunk"),
            ]
            if clen == 0:
                rec, end = body + 40, body + n
                while rec + 9 <= end:
                    fields.append((rec + 1, 8, "chunk"))
                    rec += 9 + struct.unpack_from("<Q", data, rec + 1)[0]
        elif op == 0x07:  # message index: entries' byte length, then (time, offset) pairs
            (nbytes,) = struct.unpack_from("<I", data, body + 2)
            fields.append((body + 2, 4, "index"))
            entries += range(body + 6, body + 6 + nbytes, 16)
            fields += [(e + 8, 8, "index") for e in range(body + 6, body + 6 + nbytes, 16)]
        elif op in (0x03, 0x0C):  # schema (after its id), metadata: name length
            fields.append((body + (2 if op == 0x03 else 0), 4, "record"))
        elif op == 0x04:  # channel: topic length
            fields.append((body + 4, 4, "record"))
        elif op == 0x09:  # attachment: name length
            fields.append((body + 16, 4, "record"))
        elif op == 0x08:  # chunk index: chunk offset and length, index map length
            fields += [
                (body + 16, 8, "summary"),
                (body + 24, 8, "summary"),
                (body + 32, 4, "summary"),
            ]
        elif op in (0x0A, 0x0D):  # attachment / metadata index: offset, length
            fields += [(body, 8, "summary"), (body + 8, 8, "summary")]
        elif op == 0x0E:  # summary offset: group start, length
            fields += [(body + 1, 8, "summary"), (body + 9, 8, "summary")]
        elif op == 0x02:  # footer: summary start, summary offset start
            fields += [(body, 8, "summary"), (body + 8, 8, "summary")]
            footer_at = at
            break
        at = body + n
    (summary_start,) = struct.unpack_from("<Q", data, footer_at + 9)
    return Layout(records, int(summary_start), footer_at, fields, entries)


def _flip(buf: bytearray, rng: np.random.Generator, lo: int, hi: int) -> str:
    n = int(rng.integers(1, 9))
    at = rng.integers(lo, hi, n)
    for a in at.tolist():
        buf[a] ^= 1 << int(rng.integers(0, 8))
    return f"{n} bit(s) at {sorted(at.tolist())[:3]}"


def _zero(buf: bytearray, rng: np.random.Generator, lo: int, hi: int, most: int) -> str:
    n = int(rng.integers(1, most + 1))
    a = int(rng.integers(lo, hi))
    b = min(hi, a + n)
    buf[a:b] = bytes(b - a)
    return f"{b - a} zero bytes at {a}"


def _inflate(buf: bytearray, rng: np.random.Generator, at: int, width: int) -> str:
    fmt = {2: "<H", 4: "<I", 8: "<Q"}[width]
    (old,) = struct.unpack_from(fmt, buf, at)
    bits = 8 * width
    new = 2**bits - 1 if rng.random() < 0.2 else (old + (1 << int(rng.integers(8, bits)))) % 2**bits
    struct.pack_into(fmt, buf, at, new)
    return f"u{bits} at {at}: {old} -> {new}"


def _duplicate(data: bytes, rng: np.random.Generator, lo: int, hi: int) -> tuple[bytes, str]:
    n = int(rng.integers(1, 4097))
    a = int(rng.integers(lo, hi))
    piece = data[a : min(hi, a + n)]
    b = a + len(piece) if rng.random() < 0.5 else int(rng.integers(lo, hi + 1))
    return data[:b] + piece + data[b:], f"{len(piece)} bytes from {a} inserted at {b}"


def mutate(data: bytes, lay: Layout, kind: str, rng: np.random.Generator) -> tuple[bytes, str]:
    """One mutant of ``data`` of ``kind`` (see :data:`KINDS`) and what was done."""
    buf = bytearray(data)
    size = len(data)
    if kind == "flip":
        what = _flip(buf, rng, 0, size)
        return bytes(buf), what
    if kind == "zero":
        what = _zero(buf, rng, 0, size, 4096)
        return bytes(buf), what
    if kind == "truncate":
        n = int(rng.integers(0, size))
        return data[:n], f"cut to {n} of {size} bytes"
    if kind == "duplicate":
        return _duplicate(data, rng, 0, size)
    if kind == "inflate":
        groups = sorted({g for *_, g in lay.fields})  # a group first: indexes hold most fields
        group = groups[int(rng.integers(len(groups)))]
        mine = [f for f in lay.fields if f[2] == group]
        at, width, _ = mine[int(rng.integers(len(mine)))]
        what = _inflate(buf, rng, at, width)
        return bytes(buf), f"{group}: {what}"
    if kind in ("summary", "summary_recrc"):
        lo = lay.summary_start
        hi = size if kind == "summary" else lay.footer_at + 25  # up to the CRC field
        op = int(rng.integers(0, 4 if kind == "summary" else 3))
        if op == 0:
            what = _flip(buf, rng, lo, hi)
        elif op == 1:
            what = _zero(buf, rng, lo, hi, 64)
        elif op == 2:
            mine = [f for f in lay.fields if lo <= f[0] and f[0] + f[1] <= hi]
            at, width, _ = mine[int(rng.integers(len(mine)))]
            what = _inflate(buf, rng, at, width)
        else:
            out, what = _duplicate(data, rng, lo, size)
            return out, f"summary: {what}"
        if kind == "summary_recrc":
            crc = zlib.crc32(bytes(buf[lo : lay.footer_at + 25]))
            struct.pack_into("<I", buf, lay.footer_at + 25, crc)
            what += ", CRC recomputed"
        return bytes(buf), f"summary: {what}"
    if kind == "index":
        k = int(rng.integers(len(lay.index_entries) - 1))
        at = lay.index_entries[k]
        if rng.random() < 0.5 and lay.index_entries[k + 1] == at + 16:
            buf[at + 8 : at + 16] = data[at + 24 : at + 32]  # offset of the next entry
            return bytes(buf), f"index entry at {at} pointed at the next message"
        what = "index: " + _flip(buf, rng, at, at + 16)
        return bytes(buf), what
    raise ValueError(f"unknown mutation kind {kind!r}")


def make_mutant(
    corpus: list[bytes], layouts: list[Layout], seed: int, index: int
) -> tuple[int, str, bytes, str]:
    """Mutant number ``index`` of a campaign: (source number, kind, bytes, description)."""
    kind = KINDS[index % len(KINDS)]
    source = (index // len(KINDS)) % len(corpus)
    rng = np.random.default_rng([seed, index])
    data = corpus[source]
    for _ in range(10):  # draw again when a mutation changes nothing (zeros over zeros)
        out, what = mutate(data, layouts[source], kind, rng)
        if out != data:
            break
    return source, kind, out, what


# --- oracle ------------------------------------------------------------------------------------


def _h(*parts: Any) -> str:
    h = hashlib.blake2b(digest_size=16)
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(repr((p.dtype.str, p.shape)).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        elif isinstance(p, bytes | bytearray | memoryview):
            h.update(bytes(p))
        else:
            h.update(repr(p).encode())
        h.update(b"\x00")
    return h.hexdigest()


def decode_all(path: Path) -> dict[str, str]:
    """Everything a reader gives, as digests: metadata records, attachments (names, bytes,
    decoded references), each stream's index (count, times) and messages (times, sequence,
    payload), and the decoded arrays of every ``read_*`` method."""
    out: dict[str, str] = {}
    with EpisodeReader(path) as ep:
        out["records"] = _h(json.dumps(ep.records, sort_keys=True))
        out["info"] = _h(ep.info, ep.format_version, sorted(ep.sensors.items()), ep.start_ns)
        out["attachment_names"] = _h(sorted(ep.attachment_names()))
        atts = sorted((a.name, a.media_type, bytes(a.data)) for a in ep.iter_attachments())
        out["attachments"] = _h(atts)
        for sensor in ("gelsight", "evetac"):
            ref = ep.reference(sensor)
            out[f"reference.{sensor}"] = _h(None if ref is None else ref)
        for name, st in sorted(ep.streams.items()):
            out[f"index.{name}"] = _h(st.count, st.first_ns, st.last_ns, st.schema, st.log_times)
            h = hashlib.blake2b(digest_size=16)
            for m in ep.iter_messages(name):
                h.update(struct.pack("<qqq", m.log_time, m.publish_time, m.sequence))
                h.update(len(m.data).to_bytes(8, "little"))
                h.update(m.data)
            out[f"messages.{name}"] = h.hexdigest()
            if name in ("wrist", "gelsight", "evetac_frames"):
                out[f"decoded.{name}"] = _h(*ep.read_images(name))
        if ep.has("evetac"):
            out["decoded.evetac"] = _h(ep.read_events())
        if ep.has("ee_pose"):
            out["decoded.ee_pose"] = _h(*ep.read_poses())
        if ep.has("action"):
            out["decoded.action"] = _h(*ep.read_actions())
        if ep.has("gripper"):
            out["decoded.gripper"] = _h(*ep.read_gripper())
    return out


# --- one mutant --------------------------------------------------------------------------------


class Hang(BaseException):
    """The time limit of one mutant ran out (a BaseException: library code must not catch it)."""


@dataclass(slots=True)
class Outcome:
    """What happened to one mutant; :attr:`verdict` is the worst of hang, accepted_differing,
    traceback, accepted_identical, rejected (the module docstring)."""

    index: int
    source: int
    kind: str
    what: str
    validate_ok: bool = False
    info_ok: bool = False
    decoded: str = ""  # same, differs, refused, traceback
    differs: list[str] = field(default_factory=list)
    tracebacks: list[str] = field(default_factory=list)
    hang: str = ""
    seconds: float = 0.0
    first_problem: str = ""

    @property
    def verdict(self) -> str:
        if self.hang:
            return "hang"
        if self.validate_ok and self.decoded != "same":
            return "accepted_differing"
        if self.tracebacks:
            return "traceback"
        return "accepted_identical" if self.validate_ok else "rejected"


def _guard(where: str, out: Outcome, fn: Callable[[], Any]) -> tuple[bool, Any]:
    """Run ``fn``: (True, result), or (False, None) after a MitasError (a refusal) or any other
    exception (recorded as a traceback)."""
    try:
        return True, fn()
    except MitasError:
        return False, None
    except Exception as err:  # what a user would see as a traceback
        line = str(err).splitlines()[0][:120] if str(err) else ""
        out.tracebacks.append(f"{where}: {type(err).__name__}: {line}")
        return False, None


def run_one(path: Path, expected: dict[str, str], out: Outcome, timeout_s: float) -> Outcome:
    """Validate, summarise and decode the mutant at ``path`` into ``out``."""

    def alarm(_signum: int, _frame: Any) -> None:
        raise Hang

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    t0 = time.perf_counter()
    stage = "validate"
    try:
        ok, problems = _guard("validate", out, lambda: validate_episode(path))
        out.validate_ok = ok and not problems
        if problems:
            out.first_problem = problems[0].message[:120]
        stage = "info"
        out.info_ok, _ = _guard("info", out, lambda: json.dumps(summarize_episode(path).to_json()))
        stage = "reader"
        ok, got = _guard("reader", out, lambda: decode_all(path))
        if not ok:
            out.decoded = "traceback" if out.tracebacks and "reader" in out.tracebacks[-1] else ""
            out.decoded = out.decoded or "refused"
        else:
            keys = expected.keys() | got.keys()
            out.differs = sorted(k for k in keys if got.get(k) != expected.get(k))
            out.decoded = "differs" if out.differs else "same"
    except Hang:
        out.hang = f"over {timeout_s:g} s in {stage}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    out.seconds = time.perf_counter() - t0
    return out


# --- campaign ----------------------------------------------------------------------------------

_STATE: dict[str, Any] = {}
MEMORY_LIMIT = 6 * 2**30  # per worker, so that an inflated length cannot exhaust the machine


def _init_worker(
    corpus: list[bytes], layouts: list[Layout], expected: list[dict[str, str]], seed: int,
    timeout_s: float, folder: str,
) -> None:  # fmt: skip
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    _STATE.update(corpus=corpus, layouts=layouts, expected=expected, seed=seed)
    _STATE.update(timeout_s=timeout_s, path=Path(folder) / f"mutant-{os.getpid()}.mcap")


def _work(index: int) -> Outcome:
    s = _STATE
    source, kind, data, what = make_mutant(s["corpus"], s["layouts"], s["seed"], index)
    path: Path = s["path"]
    path.write_bytes(data)
    return run_one(path, s["expected"][source], Outcome(index, source, kind, what), s["timeout_s"])


@dataclass
class Figures:
    """The result of a campaign."""

    outcomes: list[Outcome]
    cli_runs: int = 0
    cli_tracebacks: list[str] = field(default_factory=list)
    cli_traceback_mutants: set[int] = field(default_factory=set)
    cli_disagreements: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def count(self, verdict: str, kind: str | None = None) -> int:
        return sum(o.verdict == verdict and kind in (None, o.kind) for o in self.outcomes)

    @property
    def tracebacks(self) -> int:
        """Mutants that gave a traceback, in-process or through the CLI."""
        mine = {o.index for o in self.outcomes if o.tracebacks}
        return len(mine | self.cli_traceback_mutants)

    @property
    def opened_differing(self) -> int:
        return sum(o.decoded == "differs" for o in self.outcomes)

    def lines(self) -> list[str]:
        """Human-readable detail, then machine-readable ``name: value`` lines."""
        out = []
        for verdict in ("traceback", "hang", "accepted_differing"):
            bad = [o for o in self.outcomes if o.verdict == verdict]
            causes = Counter((o.kind, _cause(o)) for o in bad)
            for (kind, cause), n in causes.most_common(12):
                out.append(f"  {verdict} {kind} x{n}: {cause}")
            for o in bad[:3]:
                out.append(f"    e.g. mutant {o.index} ({o.kind}, source {o.source}): {o.what}")
        out += [f"  cli traceback: {t}" for t in self.cli_tracebacks[:5]]
        out += [f"  cli disagrees: {t}" for t in self.cli_disagreements[:5]]
        figures = {
            "mutants": len(self.outcomes),
            "tracebacks": self.tracebacks,
            "hangs": self.count("hang"),
            "accepted_differing": self.count("accepted_differing"),
            "accepted_identical": self.count("accepted_identical"),
            "rejected": self.count("rejected"),
            "opened_differing": self.opened_differing,
            "cli_runs": self.cli_runs,
            "cli_tracebacks": len(self.cli_tracebacks),
            "cli_disagreements": len(self.cli_disagreements),
        }
        for kind in KINDS:
            for verdict in ("traceback", "hang", "accepted_differing", "accepted_identical"):
                figures[f"{kind}.{verdict}"] = self.count(verdict, kind)
            figures[f"{kind}.rejected"] = self.count("rejected", kind)
            figures[f"{kind}.opened_differing"] = sum(
                o.decoded == "differs" and o.kind == kind for o in self.outcomes
            )
        times = [o.seconds for o in self.outcomes] or [0.0]
        figures |= {"mean_mutant_s": round(sum(times) / len(times), 3)}
        figures |= {"slowest_mutant_s": round(max(times), 3), "seconds": round(self.seconds, 1)}
        return out + [f"{k}: {v}" for k, v in figures.items()]


def _cause(o: Outcome) -> str:
    if o.tracebacks:
        return o.tracebacks[0]
    if o.hang:
        return o.hang
    return f"differs: {', '.join(o.differs[:4])}" if o.differs else "the reader refuses it"


def run_campaign(
    corpus_paths: list[Path],
    *,
    mutants: int,
    seed: int = 0,
    jobs: int = 1,
    timeout_s: float = 20.0,
    cli_sample: int = 4,
    cli_extra: int = 8,
    progress: Callable[[int, int], None] | None = None,
) -> Figures:
    """Run ``mutants`` mutants over the corpus in ``jobs`` worker processes, then a sample of
    them (``cli_sample`` drawn, plus up to ``cli_extra`` that gave a traceback or hung) through
    the real CLI."""
    t0 = time.perf_counter()
    corpus = [p.read_bytes() for p in corpus_paths]
    layouts = [layout(d) for d in corpus]
    expected = [decode_all(p) for p in corpus_paths]
    outcomes: dict[int, Outcome] = {}
    with tempfile.TemporaryDirectory(prefix="mitas-fuzz-") as folder:
        ctx = multiprocessing.get_context("fork")
        args = (corpus, layouts, expected, seed, timeout_s, folder)
        with ctx.Pool(jobs, _init_worker, args, maxtasksperchild=200) as pool:
            results = pool.imap_unordered(_work, range(mutants), chunksize=1)
            for _ in range(mutants):
                try:
                    o = results.next(timeout=3 * timeout_s + 30)
                except multiprocessing.TimeoutError:
                    break  # a worker hung past its own alarm, or died: the rest are hangs
                outcomes[o.index] = o
                if progress:
                    progress(len(outcomes), mutants)
            pool.terminate()
        for i in range(mutants):
            if i not in outcomes:
                source, kind, _, what = make_mutant(corpus, layouts, seed, i)
                outcomes[i] = Outcome(i, source, kind, what, hang="worker hung or died")
        figures = Figures([outcomes[i] for i in range(mutants)])
        rng = np.random.default_rng([seed, 2**31])
        sample = set(rng.choice(mutants, min(cli_sample, mutants), replace=False).tolist())
        extra = [o.index for o in figures.outcomes if o.tracebacks or o.hang[:4] == "over"]
        sample |= set(extra[:cli_extra])
        for i in sorted(sample):
            _run_cli(figures, outcomes[i], make_mutant(corpus, layouts, seed, i)[2], Path(folder))
    figures.seconds = time.perf_counter() - t0
    return figures


def _cli(args: list[str]) -> tuple[int, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MITAS_DEBUG": ""}
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "mitas_cli.main", *args],
            capture_output=True, text=True, env=env, timeout=120, cwd=ROOT,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return -1, "timeout"
    return proc.returncode, proc.stdout + proc.stderr


def _run_cli(figures: Figures, o: Outcome, data: bytes, folder: Path) -> None:
    """``mitas validate FILE`` and ``mitas info FILE --json`` on one mutant: no traceback, and the
    exit codes the in-process calls imply."""
    path = folder / f"cli-{o.index}.mcap"
    path.write_bytes(data)
    runs = ((["validate", str(path)], o.validate_ok), (["info", str(path), "--json"], o.info_ok))
    for args, ok in runs:
        figures.cli_runs += 1
        code, text = _cli(args)
        name = f"mitas {args[0]} on mutant {o.index} ({o.kind})"
        if "Traceback" in text or code not in (0, 1, 2):
            figures.cli_tracebacks.append(f"{name}: exit {code}: {text.strip().splitlines()[-1:]}")
            figures.cli_traceback_mutants.add(o.index)
        elif (code == 0) != ok and not o.tracebacks and not o.hang:
            figures.cli_disagreements.append(f"{name}: exit {code}, in-process ok={ok}")
    path.unlink()
