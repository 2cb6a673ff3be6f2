"""mitas episodes → a LeRobot v3.0 dataset (what ``LeRobotDataset`` loads), without lerobot.

Layout (LeRobot ``codebase_version`` ``v3.0``)::

    OUT/meta/info.json                      features, fps, path templates, totals
    OUT/meta/stats.json                     per feature: min, max, mean, std, count, q01..q99
    OUT/meta/tasks.parquet                  task strings (index) → task_index
    OUT/meta/episodes/chunk-000/file-000.parquet   one row per episode (lengths, indices,
                                                   video spans, per-episode stats)
    OUT/data/chunk-000/file-000.parquet     one row per frame, every episode
    OUT/videos/observation.images.<key>/chunk-CCC/file-FFF.mp4   one file per episode

Each episode is sampled on a uniform ``fps`` grid from the latest start to the earliest end of
the streams it exports; every sample takes the latest message at or before its time (the mitas
sampling policy). ``observation.state`` = end-effector x, y, z (m), yaw (rad) and, when every
episode has a gripper, its width (m); ``action`` = the commanded delta (dx, dy, dz m, dyaw rad)
in force at that time (not rescaled when ``fps`` differs from the control rate). Videos:
``wrist``, ``gelsight`` and ``evetac`` (the integrated event image, grey as RGB; made from the
raw events over the last 5 ms when the episode has no ``evetac_frames``), H.264 yuv420p, odd
sizes cropped to even. Raw events, native rates, gripper force and calibration do not go.

The dataset is built under ``OUT.partial`` and renamed to ``OUT`` only when complete.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode import EpisodeReader
from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL, EVENT_FRAME_STEP
from mitas_data.errors import ConfigError, DataError, MissingStreamError, MitasError, UsageError
from mitas_data.functional.frames import latest_at_or_before

from .video import CODEC, PIX_FMT, VideoWriter, even_shape

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
#: Streams that can become videos, and their feature keys.
VIDEO_STREAMS = ("wrist", "gelsight", "evetac")
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
#: Window of raw events integrated into one ``evetac`` image when there are no frames, ns.
EVENT_WINDOW_NS = 5_000_000
ACTION_NAMES = ["dx", "dy", "dz", "dyaw"]
POSE_NAMES = ["x", "y", "z", "yaw"]

ProgressFn = Callable[[int, int], None]


def video_key(stream: str) -> str:
    return f"observation.images.{stream}"


@dataclass(frozen=True, slots=True)
class ExportResult:
    """What :func:`export_lerobot` wrote: the dataset folder, episodes, frames, video keys,
    frames per source episode and the time taken, s."""

    root: Path
    episodes: int
    frames: int
    streams: tuple[str, ...]
    seconds: float
    lengths: dict[Path, int] = field(default_factory=dict)


@dataclass(slots=True)
class _Plan:
    streams: tuple[str, ...]
    shapes: dict[str, tuple[int, int]]  # stream → (height, width) after cropping to even
    gripper: bool
    tasks: list[str]
    robot: str


def export_lerobot(
    episodes: Sequence[Path],
    out: Path,
    *,
    fps: int = 15,
    streams: Sequence[str] | None = None,
    overwrite: bool = False,
    robot_type: str | None = None,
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
            f"must be a whole number of frames per second >= 1, got {fps}", field="fps"
        )
    out = Path(out)
    if out.exists() and not overwrite:
        raise UsageError("output exists", path=out, hint="pass --overwrite to replace it")
    plan = _plan(paths, streams, robot_type)
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        lengths = _Builder(tmp, plan, int(fps)).run(paths, on_episode)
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
    )


# --- planning -----------------------------------------------------------------------------------


def _has(ep: EpisodeReader, stream: str) -> bool:
    return ep.has(stream) and ep.streams[stream].count > 0


def _source(ep: EpisodeReader, stream: str) -> str | None:
    """The episode stream a video is made from (None: the episode lacks it)."""
    if stream == "evetac":
        return next((s for s in ("evetac_frames", "evetac") if _has(ep, s)), None)
    return stream if _has(ep, stream) else None


def _plan(paths: list[Path], streams: Sequence[str] | None, robot_type: str | None) -> _Plan:
    if streams is not None:
        unknown = [s for s in streams if s not in VIDEO_STREAMS]
        if unknown:
            raise ConfigError(
                f"unknown stream(s) {', '.join(unknown)}; choose among {', '.join(VIDEO_STREAMS)}",
                field="streams",
            )
    shapes: dict[str, tuple[int, int]] = {}
    present: list[set[str]] = []
    gripper = True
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
            gripper &= _has(ep, "gripper")
            if ep.info.task not in tasks:
                tasks.append(ep.info.task)
            robot = robot or ep.info.robot
            have = {s for s in VIDEO_STREAMS if _source(ep, s) is not None}
            present.append(have)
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
    common = set.intersection(*present)
    if streams is None:
        chosen = tuple(s for s in VIDEO_STREAMS if s in common)
    else:
        for p, have in zip(paths, present, strict=True):
            lacking = [s for s in streams if s not in have]
            if lacking:
                raise MissingStreamError(
                    f"the episode has no {', '.join(lacking)} images to export",
                    path=p,
                    stream=lacking[0],
                    hint="leave the stream out of --streams",
                )
        chosen = tuple(dict.fromkeys(streams))
    return _Plan(chosen, {s: shapes[s] for s in chosen}, gripper, tasks, robot or "unknown")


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


def image_stats(hist: NDArray[np.int64]) -> dict[str, Any]:
    """LeRobot stats of a video feature from per-channel value histograms ``[3, 256]``: values
    in [0, 1], shaped (3, 1, 1) as nested lists; ``count`` = [pixels per channel]."""
    v = np.arange(256, dtype=np.float64) / 255.0
    n = hist.sum(axis=1).astype(np.float64)
    mean = (hist * v).sum(axis=1) / n
    std = np.sqrt(np.maximum((hist * v**2).sum(axis=1) / n - mean**2, 0.0))
    cdf = np.cumsum(hist, axis=1) / n[:, None]

    def per(values: NDArray[np.float64]) -> list[list[list[float]]]:
        return [[[float(x)]] for x in values]

    out: dict[str, Any] = {
        "min": per(np.array([v[np.flatnonzero(h)[0]] for h in hist])),
        "max": per(np.array([v[np.flatnonzero(h)[-1]] for h in hist])),
        "mean": per(mean),
        "std": per(std),
        "count": [int(n[0])],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = per(v[np.argmax(cdf >= q, axis=1)])
    return out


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


class _Builder:
    def __init__(self, root: Path, plan: _Plan, fps: int) -> None:
        self.root, self.plan, self.fps = root, plan, fps
        self.pa, self.pq = _pa()
        self.state_names = POSE_NAMES + (["gripper_width"] if plan.gripper else [])
        pa = self.pa
        self.schema = pa.schema(
            [
                ("observation.state", pa.list_(pa.float32(), len(self.state_names))),
                ("action", pa.list_(pa.float32(), 4)),
                ("timestamp", pa.float32()),
                ("frame_index", pa.int64()),
                ("episode_index", pa.int64()),
                ("index", pa.int64()),
                ("task_index", pa.int64()),
            ]
        )
        self.columns: dict[str, list[NDArray[Any]]] = {n: [] for n in self.schema.names}
        self.hists = {s: np.zeros((3, 256), np.int64) for s in plan.streams}
        self.episode_rows: list[dict[str, Any]] = []

    def run(self, paths: list[Path], on_episode: ProgressFn | None) -> dict[Path, int]:
        self.root.mkdir(parents=True)
        data = self.root / DATA_PATH.format(chunk_index=0, file_index=0)
        data.parent.mkdir(parents=True)
        lengths: dict[Path, int] = {}
        total = 0
        with self.pq.ParquetWriter(data, self.schema, compression="snappy") as writer:
            for i, p in enumerate(paths):
                try:
                    n = self._episode(p, i, total, writer)
                except MitasError:
                    raise
                except Exception as err:  # PyAV / pyarrow / OS errors
                    raise DataError(f"cannot export: {err}", path=p) from err
                lengths[p] = n
                total += n
                if on_episode is not None:
                    on_episode(i + 1, len(paths))
        self._meta(total)
        return lengths

    def _episode(self, path: Path, index: int, offset: int, writer: Any) -> int:
        plan = self.plan
        with EpisodeReader(path) as ep:
            used = ["ee_pose", "action"] + [_source(ep, s) or s for s in plan.streams]
            infos = [ep.streams[s] for s in used]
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
            episode_stats: dict[str, Any] = {}
            video_meta: dict[str, Any] = {}
            for s in plan.streams:
                key = video_key(s)
                chunk, file = divmod(index, CHUNKS_SIZE)
                target = self.root / VIDEO_PATH.format(
                    video_key=key, chunk_index=chunk, file_index=file
                )
                src = _source(ep, s) or s
                images = (
                    _event_images(ep, grid)
                    if src == "evetac"
                    else latest_frames(ep.iter_images(src), grid)
                )
                h, w = plan.shapes[s]
                hist = np.zeros((3, 256), np.int64)
                with VideoWriter(target, fps=self.fps, height=h, width=w) as vw:
                    for img in images:
                        rgb = _rgb(img)[:h, :w]
                        if rgb.shape[:2] != (h, w):
                            raise DataError(
                                f"frame is {rgb.shape[1]} x {rgb.shape[0]} px, expected {w} x {h}",
                                path=path,
                                stream=src,
                            )
                        vw.write(rgb)
                        hist += _hist(rgb)
                if vw.count != n:
                    raise DataError(f"wrote {vw.count} of {n} frames", path=path, stream=src)
                self.hists[s] += hist
                episode_stats[key] = image_stats(hist)
                video_meta |= {
                    f"videos/{key}/chunk_index": chunk,
                    f"videos/{key}/file_index": file,
                    f"videos/{key}/from_timestamp": 0.0,
                    f"videos/{key}/to_timestamp": n / self.fps,
                }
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
        writer.write_table(self._table(cols))
        for name, v in cols.items():
            self.columns[name].append(v)
            episode_stats[name] = numeric_stats(v)
        row: dict[str, Any] = {
            "episode_index": index,
            "tasks": [task],
            "length": n,
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": offset,
            "dataset_to_index": offset + n,
            **video_meta,
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
            "mitas/source": str(path),
        }
        for feat, st in episode_stats.items():
            row |= {f"stats/{feat}/{k}": v for k, v in st.items()}
        self.episode_rows.append(row)
        return n

    def _table(self, cols: dict[str, NDArray[Any]]) -> Any:
        pa = self.pa
        arrays = []
        for f in self.schema:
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
                    "video.pix_fmt": PIX_FMT,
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
            "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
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
        stats |= {video_key(s): image_stats(h) for s, h in self.hists.items()}
        _write_json(meta / "stats.json", stats)
        # tasks: a pandas frame indexed by the task string (what LeRobot reads with pandas)
        tasks = pa.table(
            {
                "task_index": pa.array(range(len(self.plan.tasks)), pa.int64()),
                "__index_level_0__": pa.array(self.plan.tasks, pa.string()),
            }
        )
        pq.write_table(
            tasks.replace_schema_metadata({b"pandas": _pandas_meta()}), meta / "tasks.parquet"
        )
        episodes = self.root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes.parent.mkdir(parents=True)
        keys = list(self.episode_rows[0])
        table = pa.Table.from_pydict({k: [r[k] for r in self.episode_rows] for k in keys})
        pq.write_table(table, episodes, compression="snappy")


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
