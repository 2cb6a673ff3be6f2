"""mitas episodes → a LeRobot v3.0 dataset (what ``LeRobotDataset`` loads), without lerobot.

Layout (LeRobot ``codebase_version`` ``v3.0``, packed as LeRobot's own writer packs it)::

    OUT/meta/info.json                      features, fps, path templates, totals, size limits
    OUT/meta/stats.json                     per feature: min, max, mean, std, count, q01..q99
    OUT/meta/tasks.parquet                  task strings (index) → task_index
    OUT/meta/episodes/chunk-000/file-000.parquet   one row per episode (lengths, indices,
                                                   data and video spans, per-episode stats)
    OUT/data/chunk-CCC/file-FFF.parquet     one row per frame, episodes concatenated into files
                                            of up to ``data_files_size_in_mb``
    OUT/videos/observation.images.<key>/chunk-CCC/file-FFF.mp4   episodes concatenated into
                                            files of up to ``video_files_size_in_mb``
    OUT/meta/mitas.json                     what LeRobot has no field for: sources (name and
                                            SHA-256, never a local path), codecs, constants
    OUT/meta/mitas/gelsight_reference/episode_IIIIII.png   each episode's no-contact frame

Each episode is sampled on a uniform ``fps`` grid from the latest start to the earliest end of
the streams it exports; every sample takes the latest message at or before its time (the mitas
sampling policy). ``observation.state`` = end-effector x, y, z (m), yaw (rad) and, when every
episode has a gripper whose width is not constant over the dataset, its width (m; a constant
width goes to ``meta/mitas.json``); ``action`` = the commanded delta (dx, dy, dz m, dyaw rad)
in force at that time (not rescaled when ``fps`` differs from the control rate).

Videos: ``wrist`` (H.264 yuv420p, crf 23: camera footage), ``gelsight`` and ``evetac`` (the
integrated event image, grey as RGB; from the raw events over the last 5 ms when the episode
has no ``evetac_frames``) near-lossless (H.264 4:4:4, crf 0). Image statistics are computed on
the decoded frames, what a reader gets. ``observation.evetac.counts`` (uint8, shape
``[2, H, W]``: ON, OFF) counts every raw event of each frame's interval ``[t − 1/fps, t)`` at its
pixel, saturating at 255, so no event is dropped between frames. Raw event times within a frame,
native rates, gripper force and calibration do not go.

The dataset is built under ``OUT.partial`` and renamed to ``OUT`` only when complete.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode import EpisodeReader
from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL, EVENT_FRAME_STEP
from mitas_data.errors import ConfigError, DataError, MissingStreamError, MitasError, UsageError
from mitas_data.functional.frames import latest_at_or_before
from mitas_data.outputs import refuse_existing

from .video import CAMERA, CODEC, NEAR_LOSSLESS, VideoCodec, VideoWriter, decode_rgb, even_shape

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
REFERENCE_PATH = "meta/mitas/gelsight_reference/episode_{episode_index:06d}.png"
#: Streams that can become videos, their feature keys and encodings.
VIDEO_STREAMS = ("wrist", "gelsight", "evetac")
VIDEO_CODECS: dict[str, VideoCodec] = {
    "wrist": CAMERA,
    "gelsight": NEAR_LOSSLESS,
    "evetac": NEAR_LOSSLESS,
}
COUNTS_KEY = "observation.evetac.counts"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
#: Window of raw events integrated into one ``evetac`` image when there are no frames, ns.
EVENT_WINDOW_NS = 5_000_000
ACTION_NAMES = ["dx", "dy", "dz", "dyaw"]
POSE_NAMES = ["x", "y", "z", "yaw"]
#: Natural-language task strings of the simulated tasks (``--task-text`` overrides).
TASK_TEXT = {
    "key_insertion": "insert the key into the lock",
    "wiping": "wipe the marked line with the eraser",
}

ProgressFn = Callable[[int, int], None]


def video_key(stream: str) -> str:
    return f"observation.images.{stream}"


@dataclass(frozen=True, slots=True)
class ExportResult:
    """What :func:`export_lerobot` wrote: the dataset folder, episodes, frames, video keys,
    whether event counts went, frames per source episode, and the time taken, s."""

    root: Path
    episodes: int
    frames: int
    streams: tuple[str, ...]
    seconds: float
    lengths: dict[Path, int] = field(default_factory=dict)
    event_counts: bool = False


@dataclass(slots=True)
class _Plan:
    streams: tuple[str, ...]
    shapes: dict[str, tuple[int, int]]  # stream → (height, width) after cropping to even
    gripper: bool  # gripper width in observation.state
    constants: dict[str, float]  # constant state dimensions left out, name → value
    tasks: list[str]  # task identifiers, in task_index order
    robot: str
    counts_hw: tuple[int, int] | None  # Evetac sensor (height, width) when counts go


def export_lerobot(
    episodes: Sequence[Path],
    out: Path,
    *,
    fps: int = 15,
    streams: Sequence[str] | None = None,
    overwrite: bool = False,
    robot_type: str | None = None,
    task_text: Mapping[str, str] | None = None,
    event_counts: bool | None = None,
    data_file_mb: float = DATA_FILES_SIZE_IN_MB,
    video_file_mb: float = VIDEO_FILES_SIZE_IN_MB,
    on_episode: ProgressFn | None = None,
) -> ExportResult:
    """Write ``episodes`` (mitas files) as one LeRobot v3.0 dataset in the folder ``out``.

    Args:
        episodes: mitas episode files, in dataset order (their index in it is the LeRobot
            ``episode_index``).
        out: dataset folder; must not exist unless ``overwrite``.
        fps: sampling rate of the dataset, Hz (LeRobot stores an integer).
        streams: videos to write among ``wrist``, ``gelsight``, ``evetac`` (default: those
            every episode has).
        overwrite: replace an existing ``out``.
        robot_type: ``robot_type`` in info.json (default: the first episode's robot).
        task_text: task identifier → the natural-language string stored as the task (default
            :data:`TASK_TEXT`; an unknown identifier stays as it is).
        event_counts: write ``observation.evetac.counts`` (default: when every episode has raw
            Evetac events).
        data_file_mb, video_file_mb: a data or video file takes further episodes until it
            exceeds this size, MB (LeRobot's ``data_files_size_in_mb``,
            ``video_files_size_in_mb``).
        on_episode: called as ``(done, total)`` after each episode.

    Raises:
        MitasError: bad arguments, unreadable episodes, missing streams (naming the file).
    """
    t_start = time.perf_counter()
    paths = [Path(p) for p in episodes]
    if not paths:
        raise UsageError("no episodes to export")
    if int(fps) != fps or fps < 1:
        raise ConfigError(
            f"must be a whole number of frames per second >= 1, got {fps}", field="--fps"
        )
    if not (data_file_mb > 0 and video_file_mb > 0):
        raise ConfigError("file size limits must be > 0 MB", field="--data-file-mb")
    out = Path(out)
    refuse_existing([out], overwrite=overwrite)
    plan = _plan(paths, streams, robot_type, event_counts, int(fps))
    texts = {**TASK_TEXT, **(task_text or {})}
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        builder = _Builder(tmp, plan, int(fps), texts, data_mb=data_file_mb, video_mb=video_file_mb)
        lengths = builder.run(paths, on_episode)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportResult(
        root=out,
        episodes=len(paths),
        frames=sum(lengths.values()),
        streams=plan.streams,
        seconds=time.perf_counter() - t_start,
        lengths=lengths,
        event_counts=plan.counts_hw is not None,
    )


# --- planning -----------------------------------------------------------------------------------


def _has(ep: EpisodeReader, stream: str) -> bool:
    return ep.has(stream) and ep.streams[stream].count > 0


def _source(ep: EpisodeReader, stream: str) -> str | None:
    """The episode stream a video is made from (None: the episode lacks it)."""
    if stream == "evetac":
        return next((s for s in ("evetac_frames", "evetac") if _has(ep, s)), None)
    return stream if _has(ep, stream) else None


#: A stream may be this much slower than ``fps`` (clock jitter, dropped frames) and still count
#: as supporting it.
RATE_TOLERANCE = 0.9


def _rate_hz(ep: EpisodeReader, stream: str) -> float:
    """Mean message rate of a stream over its span, Hz (its log times)."""
    info = ep.streams[stream]
    span = (info.last_ns - info.first_ns) / 1e9
    return (info.count - 1) / span if span > 0 else 0.0


def _plan(
    paths: list[Path],
    streams: Sequence[str] | None,
    robot_type: str | None,
    event_counts: bool | None,
    fps: int,
) -> _Plan:
    if streams is not None:
        unknown = [s for s in streams if s not in VIDEO_STREAMS]
        if unknown:
            raise ConfigError(
                f"unknown stream(s) {', '.join(unknown)}; choose among {', '.join(VIDEO_STREAMS)}",
                field="--streams",
            )
    shapes: dict[str, tuple[int, int]] = {}
    present: list[set[str]] = []
    gripper = True
    widths: set[float] = set()
    raw_events = True
    counts_hw: tuple[int, int] | None = None
    tasks: list[str] = []
    robot = robot_type
    for p in paths:
        with EpisodeReader(p) as ep:
            for need in ("ee_pose", "action"):
                if not _has(ep, need):
                    raise MissingStreamError(
                        "the episode has no messages; LeRobot needs state and action",
                        path=p,
                        stream=need,
                    )
            if _has(ep, "gripper"):
                widths.update(np.unique(ep.read_gripper().width).tolist())
            else:
                gripper = False
            if _has(ep, "evetac") and "evetac" in ep.sensors:
                ev_sensor = ep.sensors["evetac"]
                hw = (ev_sensor.height, ev_sensor.width)
                counts_hw = counts_hw or hw
                if hw != counts_hw:
                    raise DataError(
                        f"the Evetac sensor is {hw[1]} x {hw[0]} px, the first episode's "
                        f"{counts_hw[1]} x {counts_hw[0]}; one size per feature",
                        path=p,
                        stream="evetac",
                    )
            else:
                raw_events = False
            if ep.info.task not in tasks:
                tasks.append(ep.info.task)
            robot = robot or ep.info.robot
            have = {s for s in VIDEO_STREAMS if _source(ep, s) is not None}
            present.append(have)
            for s in ("action", "ee_pose", *(have & set(streams or VIDEO_STREAMS))):
                src = _source(ep, s) if s in VIDEO_STREAMS else s
                rate = _rate_hz(ep, src) if src is not None and src != "evetac" else math.inf
                if rate < RATE_TOLERANCE * fps:
                    raise ConfigError(
                        f"--fps {fps} is faster than the {src} stream ({rate:.1f} Hz): frames "
                        "would repeat",
                        path=p,
                        stream=src,
                        hint=f"export at --fps {max(1, round(rate))} or lower",
                    )
            for s in have & set(streams or VIDEO_STREAMS):
                sensor = ep.sensors.get(_source(ep, s) or s)
                hw = even_shape(sensor.height, sensor.width) if sensor else (0, 0)
                first = shapes.setdefault(s, hw)
                if first != hw:
                    raise DataError(
                        f"images are {hw[1]} x {hw[0]} px, the first episode's {first[1]} x "
                        f"{first[0]}; LeRobot videos have one size per key",
                        path=p,
                        stream=s,
                    )
    if event_counts is not False and not raw_events and any(_raw_events(p) for p in paths):
        lacking = next(p for p in paths if not _raw_events(p))
        raise MissingStreamError(
            "the episode has no raw Evetac events while others do",
            path=lacking,
            stream="evetac",
            hint="leave the counts out: --no-event-counts",
        )
    if event_counts and not raw_events:
        lacking = next(p for p in paths if not _raw_events(p))
        raise MissingStreamError(
            "the episode has no raw Evetac events to count",
            path=lacking,
            stream="evetac",
            hint="leave out --event-counts",
        )
    common = set.intersection(*present)
    if streams is None:
        chosen = tuple(s for s in VIDEO_STREAMS if s in common)
        for p, have in zip(paths, present, strict=True):
            lacking_s = sorted(set.union(*present) - have, key=VIDEO_STREAMS.index)
            if lacking_s:  # one dataset, one feature set: say so rather than drop a stream
                raise MissingStreamError(
                    f"the episode has no {', '.join(lacking_s)} images while others do",
                    path=p,
                    stream=lacking_s[0],
                    hint=f"choose the streams to export: --streams {','.join(chosen)}",
                )
    else:
        for p, have in zip(paths, present, strict=True):
            lacking_s = [s for s in streams if s not in have]
            if lacking_s:
                raise MissingStreamError(
                    f"the episode has no {', '.join(lacking_s)} images to export",
                    path=p,
                    stream=lacking_s[0],
                    hint="leave the stream out of --streams",
                )
        chosen = tuple(dict.fromkeys(streams))
    constants: dict[str, float] = {}
    if gripper and len(widths) == 1:
        constants["gripper_width"] = widths.pop()
        gripper = False
    return _Plan(
        chosen,
        {s: shapes[s] for s in chosen},
        gripper,
        constants,
        tasks,
        robot or "unknown",
        counts_hw if raw_events and event_counts is not False else None,
    )


def _raw_events(path: Path) -> bool:
    with EpisodeReader(path) as ep:
        return _has(ep, "evetac") and "evetac" in ep.sensors


# --- sampling (array in, array out) -------------------------------------------------------------


def sample_grid(starts_ns: Sequence[int], ends_ns: Sequence[int], fps: int) -> NDArray[np.int64]:
    """Uniform sample times ``t0 + k·1e9/fps`` (floored to ns) over the span every stream covers:
    from the latest start to the earliest end, both included."""
    t0, t1 = max(starts_ns), min(ends_ns)
    if t1 < t0:
        return np.empty(0, np.int64)
    n = (t1 - t0) * fps // 1_000_000_000 + 1
    return t0 + (np.arange(n, dtype=np.int64) * 1_000_000_000) // fps


def latest_frames(
    frames: Iterator[tuple[int, NDArray[np.uint8]]], grid: NDArray[np.int64]
) -> Iterator[NDArray[np.uint8]]:
    """For each grid time (sorted), the latest frame stamped at or before it (the first frame
    before the stream starts); reads ``frames`` (time-ordered) once, one frame held at a time."""
    it = iter(frames)
    cur = next(it, None)
    if cur is None:
        return
    nxt = next(it, None)
    for g in grid.tolist():
        while nxt is not None and nxt[0] <= g:
            cur, nxt = nxt, next(it, None)
        yield cur[1]


def _rgb(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    return np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img


def _event_images(ep: EpisodeReader, grid: NDArray[np.int64]) -> Iterator[NDArray[np.uint8]]:
    """Integrated event images of the raw events in ``[t − 5 ms, t)`` for each grid time."""
    from mitas_data.functional.events import integrate_frames

    sensor = ep.sensors["evetac"]
    for s in range(0, len(grid), 64):
        part = grid[s : s + 64]
        ev = ep.read_events(start_ns=int(part[0]) - EVENT_WINDOW_NS, end_ns=int(part[-1]))
        for g in part.tolist():
            lo, hi = np.searchsorted(ev["t"], [g - EVENT_WINDOW_NS, g])
            yield integrate_frames(
                ev[lo:hi],
                np.array([g - EVENT_WINDOW_NS, g], np.int64),
                sensor.width,
                sensor.height,
                step=EVENT_FRAME_STEP,
                neutral=EVENT_FRAME_NEUTRAL,
            )[0]


def _event_counts(
    ep: EpisodeReader, grid: NDArray[np.int64], period_ns: int
) -> Iterator[NDArray[np.uint8]]:
    """ON and OFF counts ``(2, H, W)`` of the raw events in ``[t − period, t)`` per grid time."""
    from mitas_data.functional.events import polarity_counts

    sensor = ep.sensors["evetac"]
    for s in range(0, len(grid), 64):
        part = grid[s : s + 64]
        edges = np.concatenate([[int(part[0]) - period_ns], part]).astype(np.int64)
        ev = ep.read_events(start_ns=int(edges[0]), end_ns=int(edges[-1]))
        yield from polarity_counts(ev, edges, sensor.width, sensor.height)


# --- statistics ---------------------------------------------------------------------------------


def numeric_stats(values: NDArray[np.floating[Any]] | NDArray[np.integer[Any]]) -> dict[str, Any]:
    """LeRobot stats of a (N,) or (N, D) feature: per-dimension lists, ``count`` = [N]."""
    a = np.asarray(values, np.float64)
    a = a.reshape(len(a), -1)
    out: dict[str, Any] = {
        "min": a.min(axis=0).tolist(),
        "max": a.max(axis=0).tolist(),
        "mean": a.mean(axis=0).tolist(),
        "std": a.std(axis=0).tolist(),
        "count": [len(a)],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(a, q, axis=0).tolist()
    return out


def _channel_stats(
    v: NDArray[np.float64],
    hist: NDArray[np.int64],
    mean: NDArray[np.float64],
    std: NDArray[np.float64],
    count: int,
) -> dict[str, Any]:
    """LeRobot stats per channel, shaped (C, 1, 1) as nested lists: min, max and quantiles
    from the per-channel histograms ``hist`` [C, 256] over the bin values ``v`` (256,)."""
    cdf = np.cumsum(hist, axis=1) / hist.sum(axis=1, keepdims=True)

    def per(values: NDArray[np.float64]) -> list[list[list[float]]]:
        return [[[float(x)]] for x in values]

    out: dict[str, Any] = {
        "min": per(np.array([v[np.flatnonzero(h)[0]] for h in hist])),
        "max": per(np.array([v[np.flatnonzero(h)[-1]] for h in hist])),
        "mean": per(mean),
        "std": per(std),
        "count": [count],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = per(v[np.argmax(cdf >= q, axis=1)])
    return out


def image_stats(hist: NDArray[np.int64]) -> dict[str, Any]:
    """LeRobot stats of a video feature from per-channel value histograms ``[3, 256]``: values
    in [0, 1], shaped (3, 1, 1) as nested lists; ``count`` = [pixels per channel]."""
    v = np.arange(256, dtype=np.float64) / 255.0
    n = hist.sum(axis=1).astype(np.float64)
    mean = (hist * v).sum(axis=1) / n
    std = np.sqrt(np.maximum((hist * v**2).sum(axis=1) / n - mean**2, 0.0))
    return _channel_stats(v, hist, mean, std, int(n[0]))


def count_stats(
    totals: NDArray[np.float64], squares: NDArray[np.float64], n: int, hist: NDArray[np.int64]
) -> dict[str, Any]:
    """LeRobot stats of ``observation.evetac.counts`` per polarity channel, shaped (2, 1, 1):
    from per-channel sums, sums of squares, the pixel count ``n`` and a ``[2, 256]`` histogram
    of the counts."""
    mean = totals / n
    std = np.sqrt(np.maximum(squares / n - mean**2, 0.0))
    return _channel_stats(np.arange(256, dtype=np.float64), hist, mean, std, n)


def _hist(img: NDArray[np.uint8]) -> NDArray[np.int64]:
    return np.stack([np.bincount(img[..., c].ravel(), minlength=256) for c in range(3)])


# --- writing ------------------------------------------------------------------------------------


def _pa() -> tuple[Any, Any]:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise UsageError(
            "writing LeRobot datasets needs the `pyarrow` package",
            hint="pip install 'mitas[lerobot]'",
        ) from None
    return pa, pq


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    """LeRobot's numbering: ``file`` counts up to ``CHUNKS_SIZE`` files per chunk."""
    return (chunk + 1, 0) if file + 1 >= CHUNKS_SIZE else (chunk, file + 1)


def _nested_lists(pa: Any, a: NDArray[np.uint8]) -> Any:
    """``(n, c, h, w)`` uint8 as an arrow ``list<list<list<uint8>>>`` of n rows (the storage of
    a datasets ``Array3D``)."""
    n, c, h, w = a.shape
    out = pa.array(a.reshape(-1), pa.uint8())
    for size, step in ((n * c * h, w), (n * c, h), (n, c)):
        offsets = np.arange(0, size * step + 1, step, dtype=np.int32)
        out = pa.ListArray.from_arrays(pa.array(offsets), out)
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class _PackedVideo:
    """One video key: episodes appended to one mp4 until it exceeds the size limit. When a
    file closes it is decoded, and each of its episodes gets the histogram of what a reader
    decodes (``hists``)."""

    def __init__(
        self,
        root: Path,
        key: str,
        fps: int,
        hw: tuple[int, int],
        codec: VideoCodec,
        limit_bytes: float,
    ) -> None:
        self.root, self.key, self.fps, self.hw, self.codec = root, key, fps, hw, codec
        self.limit = limit_bytes
        self.chunk, self.file = 0, 0
        self.writer: VideoWriter | None = None
        self.in_file: list[tuple[int, int]] = []  # (episode_index, frames) of the open file
        self.hists: dict[int, NDArray[np.int64]] = {}

    @property
    def path(self) -> Path:
        return self.root / VIDEO_PATH.format(
            video_key=self.key, chunk_index=self.chunk, file_index=self.file
        )

    def write_episode(
        self, index: int, frames: Iterator[NDArray[np.uint8]], *, source: Path, stream: str
    ) -> dict[str, Any]:
        """Append one episode; returns its ``videos/<key>/...`` columns."""
        h, w = self.hw
        if self.writer is None:
            self.writer = VideoWriter(self.path, fps=self.fps, height=h, width=w, codec=self.codec)
        start = self.writer.count
        for img in frames:
            rgb = _rgb(img)[:h, :w]
            if rgb.shape[:2] != (h, w):
                raise DataError(
                    f"frame is {rgb.shape[1]} x {rgb.shape[0]} px, expected {w} x {h}",
                    path=source,
                    stream=stream,
                )
            self.writer.write(rgb)
        n = self.writer.count - start
        self.in_file.append((index, n))
        row = {
            f"videos/{self.key}/chunk_index": self.chunk,
            f"videos/{self.key}/file_index": self.file,
            f"videos/{self.key}/from_timestamp": start / self.fps,
            f"videos/{self.key}/to_timestamp": (start + n) / self.fps,
        }
        if self.path.stat().st_size > self.limit:
            self.close()
        return row

    def close(self) -> None:
        if self.writer is None:
            return
        self.writer.close()
        self.writer = None
        frames = decode_rgb(self.path)
        for index, n in self.in_file:
            hist = np.zeros((3, 256), np.int64)
            got = 0
            for img in frames:
                hist += _hist(img)
                got += 1
                if got == n:
                    break
            if got != n:
                raise DataError(
                    f"{self.path.name} decodes {got} of episode {index}'s {n} frames",
                    stream=self.key,
                )
            self.hists[index] = hist
        self.in_file = []
        self.chunk, self.file = _next_file(self.chunk, self.file)


class _Builder:
    def __init__(
        self,
        root: Path,
        plan: _Plan,
        fps: int,
        texts: Mapping[str, str],
        *,
        data_mb: float,
        video_mb: float,
    ) -> None:
        self.root, self.plan, self.fps = root, plan, fps
        self.texts = [texts.get(t, t) for t in plan.tasks]  # by task_index
        self.data_mb, self.video_mb = data_mb, video_mb
        self.pa, self.pq = _pa()
        self.state_names = POSE_NAMES + (["gripper_width"] if plan.gripper else [])
        pa = self.pa
        fields = [
            ("observation.state", pa.list_(pa.float32(), len(self.state_names))),
            ("action", pa.list_(pa.float32(), 4)),
        ]
        if plan.counts_hw is not None:  # nested lists: how datasets stores an Array3D
            fields.append((COUNTS_KEY, pa.list_(pa.list_(pa.list_(pa.uint8())))))
        fields += [
            ("timestamp", pa.float32()),
            ("frame_index", pa.int64()),
            ("episode_index", pa.int64()),
            ("index", pa.int64()),
            ("task_index", pa.int64()),
        ]
        self.schema = pa.schema(fields)
        self.columns: dict[str, list[NDArray[Any]]] = {
            n: [] for n in self.schema.names if n != COUNTS_KEY
        }
        self.videos = {
            s: _PackedVideo(
                root, video_key(s), fps, plan.shapes[s], VIDEO_CODECS[s], video_mb * 1e6
            )
            for s in plan.streams
        }
        self.counts_sum = np.zeros(2)
        self.counts_sq = np.zeros(2)
        self.counts_hist = np.zeros((2, 256), np.int64)
        self.episode_rows: list[dict[str, Any]] = []
        self.sources: list[dict[str, Any]] = []
        self.data_chunk, self.data_file = 0, 0
        self.writer: Any = None

    @property
    def data_path(self) -> Path:
        return self.root / DATA_PATH.format(chunk_index=self.data_chunk, file_index=self.data_file)

    def run(self, paths: list[Path], on_episode: ProgressFn | None) -> dict[Path, int]:
        self.root.mkdir(parents=True)
        lengths: dict[Path, int] = {}
        total = 0
        try:
            for i, p in enumerate(paths):
                try:
                    n = self._episode(p, i, total)
                except MitasError:
                    raise
                except Exception as err:  # PyAV / pyarrow / OS errors
                    raise DataError(f"cannot export: {err}", path=p) from err
                lengths[p] = n
                total += n
                if on_episode is not None:
                    on_episode(i + 1, len(paths))
            self._close_data()
            for v in self.videos.values():
                v.close()
        finally:
            if self.writer is not None:
                self.writer.close()
        self._meta(total)
        return lengths

    def _close_data(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
            self.data_chunk, self.data_file = _next_file(self.data_chunk, self.data_file)

    def _episode(self, path: Path, index: int, offset: int) -> int:
        plan = self.plan
        with EpisodeReader(path) as ep:
            used = ["ee_pose", "action"] + [_source(ep, s) or s for s in plan.streams]
            if plan.counts_hw is not None:
                used.append("evetac")
            infos = [ep.streams[s] for s in dict.fromkeys(used)]
            grid = sample_grid([s.first_ns for s in infos], [s.last_ns for s in infos], self.fps)
            if len(grid) == 0:
                raise DataError("its streams " + ", ".join(used) + " share no time span", path=path)
            n = len(grid)
            poses, actions = ep.read_poses(), ep.read_actions()
            ip = latest_at_or_before(poses.times, grid)
            state = [poses.position[ip], poses.yaw[ip, None]]
            if plan.gripper:
                grip = ep.read_gripper()
                state.append(grip.width[latest_at_or_before(grip.times, grid), None])
            act = actions.delta[latest_at_or_before(actions.times, grid)]
            video_meta: dict[str, Any] = {}
            for s, packed in self.videos.items():
                src = _source(ep, s) or s
                images = (
                    _event_images(ep, grid)
                    if src == "evetac"
                    else latest_frames(ep.iter_images(src), grid)
                )
                video_meta |= packed.write_episode(index, images, source=path, stream=src)
            counts = None
            if plan.counts_hw is not None:
                counts = np.stack(list(_event_counts(ep, grid, 1_000_000_000 // self.fps)))
            reference = ep.reference("gelsight") if ep.has("gelsight") else None
            task = ep.info.task
        cols: dict[str, NDArray[Any]] = {
            "observation.state": np.concatenate(state, axis=1).astype(np.float32),
            "action": act.astype(np.float32),
            "timestamp": (np.arange(n) / self.fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, index, np.int64),
            "index": offset + np.arange(n, dtype=np.int64),
            "task_index": np.full(n, plan.tasks.index(task), np.int64),
        }
        if self.writer is None:
            self.data_path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = self.pq.ParquetWriter(self.data_path, self.schema, compression="zstd")
        data_at = (self.data_chunk, self.data_file)
        self.writer.write_table(self._table(cols, counts))
        episode_stats: dict[str, Any] = {}
        for name, v in cols.items():
            self.columns[name].append(v)
            episode_stats[name] = numeric_stats(v)
        if counts is not None:
            c = counts.reshape(n, 2, -1).astype(np.float64)
            ep_sum, ep_sq = c.sum(axis=(0, 2)), (c**2).sum(axis=(0, 2))
            ep_hist = np.stack([np.bincount(counts[:, k].ravel(), minlength=256) for k in range(2)])
            self.counts_sum += ep_sum
            self.counts_sq += ep_sq
            self.counts_hist += ep_hist
            episode_stats[COUNTS_KEY] = count_stats(ep_sum, ep_sq, c.shape[0] * c.shape[2], ep_hist)
        row: dict[str, Any] = {
            "episode_index": index,
            "tasks": [self.texts[plan.tasks.index(task)]],
            "length": n,
            "data/chunk_index": data_at[0],
            "data/file_index": data_at[1],
            "dataset_from_index": offset,
            "dataset_to_index": offset + n,
            **video_meta,
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
            "mitas/source": path.name,
            "mitas/source_sha256": _sha256(path),
        }
        if reference is not None:
            import cv2

            ref = self.root / REFERENCE_PATH.format(episode_index=index)
            ref.parent.mkdir(parents=True, exist_ok=True)
            img = _rgb(reference)
            if not cv2.imwrite(str(ref), img[..., ::-1] if img.shape[-1] == 3 else img):
                raise DataError("cannot write the GelSight reference image", path=ref)
            row["mitas/gelsight_reference"] = str(ref.relative_to(self.root))
        for feat, st in episode_stats.items():
            row |= {f"stats/{feat}/{k}": v for k, v in st.items()}
        self.episode_rows.append(row)
        self.sources.append({"name": path.name, "sha256": row["mitas/source_sha256"]})
        if self.data_path.stat().st_size > self.data_mb * 1e6:
            self._close_data()
        return n

    def _table(self, cols: dict[str, NDArray[Any]], counts: NDArray[np.uint8] | None) -> Any:
        pa = self.pa
        arrays = []
        for f in self.schema:
            if f.name == COUNTS_KEY and counts is not None:
                arrays.append(_nested_lists(pa, counts))
                continue
            v = cols[f.name]
            if v.ndim == 2:
                flat = pa.array(v.reshape(-1), pa.float32())
                arrays.append(pa.FixedSizeListArray.from_arrays(flat, v.shape[1]))
            else:
                arrays.append(pa.array(v, f.type))
        return pa.Table.from_arrays(arrays, schema=self.schema)

    def _features(self) -> dict[str, Any]:
        feats: dict[str, Any] = {}
        for s in self.plan.streams:
            h, w = self.plan.shapes[s]
            feats[video_key(s)] = {
                "dtype": "video",
                "shape": [h, w, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": h,
                    "video.width": w,
                    "video.codec": "h264" if CODEC == "libx264" else CODEC,
                    "video.pix_fmt": VIDEO_CODECS[s].pix_fmt,
                    "video.is_depth_map": False,
                    "video.fps": self.fps,
                    "video.channels": 3,
                    "has_audio": False,
                },
            }
        feats["observation.state"] = {
            "dtype": "float32",
            "shape": [len(self.state_names)],
            "names": self.state_names,
        }
        if self.plan.counts_hw is not None:
            feats[COUNTS_KEY] = {
                "dtype": "uint8",
                "shape": [2, *self.plan.counts_hw],
                "names": ["polarity", "height", "width"],
            }
        feats["action"] = {"dtype": "float32", "shape": [4], "names": ACTION_NAMES}
        feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
        for name in ("frame_index", "episode_index", "index", "task_index"):
            feats[name] = {"dtype": "int64", "shape": [1], "names": None}
        return feats

    def _meta(self, total: int) -> None:
        pa, pq = self.pa, self.pq
        meta = self.root / "meta"
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.plan.robot,
            "total_episodes": len(self.episode_rows),
            "total_frames": total,
            "total_tasks": len(self.plan.tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": self.data_mb,
            "video_files_size_in_mb": self.video_mb,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self.episode_rows)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if self.plan.streams else None,
            "features": self._features(),
        }
        _write_json(meta / "info.json", info)
        stats: dict[str, Any] = {
            name: numeric_stats(np.concatenate(parts)) for name, parts in self.columns.items()
        }
        for s, packed in self.videos.items():
            stats[video_key(s)] = image_stats(sum(packed.hists.values()))  # type: ignore[arg-type]
            for row in self.episode_rows:
                st = image_stats(packed.hists[row["episode_index"]])
                row |= {f"stats/{video_key(s)}/{k}": v for k, v in st.items()}
        if self.plan.counts_hw is not None:
            n = total * self.plan.counts_hw[0] * self.plan.counts_hw[1]
            stats[COUNTS_KEY] = count_stats(self.counts_sum, self.counts_sq, n, self.counts_hist)
        _write_json(meta / "stats.json", stats)
        # tasks: a pandas frame indexed by the task string (what LeRobot reads with pandas)
        tasks = pa.table(
            {
                "task_index": pa.array(range(len(self.texts)), pa.int64()),
                "__index_level_0__": pa.array(self.texts, pa.string()),
            }
        )
        pq.write_table(
            tasks.replace_schema_metadata({b"pandas": _pandas_meta()}), meta / "tasks.parquet"
        )
        episodes = self.root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes.parent.mkdir(parents=True)
        keys = list(dict.fromkeys(k for r in self.episode_rows for k in r))
        table = pa.Table.from_pydict({k: [r.get(k) for r in self.episode_rows] for k in keys})
        pq.write_table(table, episodes, compression="snappy")
        _write_json(
            meta / "mitas.json",
            {
                "exporter": "mitas",
                "sources": self.sources,
                "task_ids": self.plan.tasks,
                "constant_state": self.plan.constants,
                "video_codecs": {
                    video_key(s): {
                        "codec": CODEC,
                        "pix_fmt": VIDEO_CODECS[s].pix_fmt,
                        "crf": VIDEO_CODECS[s].crf,
                    }
                    for s in self.plan.streams
                },
                "evetac_counts": (
                    {
                        "key": COUNTS_KEY,
                        "channels": ["on", "off"],
                        "interval": "[t - 1/fps, t)",
                        "saturates_at": 255,
                    }
                    if self.plan.counts_hw is not None
                    else None
                ),
            },
        )


def _pandas_meta() -> bytes:
    """pandas' parquet metadata for a frame with an int64 ``task_index`` column and an unnamed
    string index (how ``DataFrame({"task_index": ...}, index=tasks).to_parquet`` stores it)."""
    return json.dumps(
        {
            "index_columns": ["__index_level_0__"],
            "column_indexes": [
                {
                    "name": None,
                    "field_name": None,
                    "pandas_type": "unicode",
                    "numpy_type": "object",
                    "metadata": {"encoding": "UTF-8"},
                }
            ],
            "columns": [
                {
                    "name": "task_index",
                    "field_name": "task_index",
                    "pandas_type": "int64",
                    "numpy_type": "int64",
                    "metadata": None,
                },
                {
                    "name": None,
                    "field_name": "__index_level_0__",
                    "pandas_type": "unicode",
                    "numpy_type": "object",
                    "metadata": None,
                },
            ],
            "creator": {"library": "pyarrow", "version": "mitas"},
            "pandas_version": "2.2.0",
        }
    ).encode()


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4, ensure_ascii=False))
