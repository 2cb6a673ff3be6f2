"""Many sources → episodes, in parallel: bags via :mod:`.rosbag`, event files via ``.eventfiles``.

Each source is converted on its own (a process per source from a pool of ``jobs``); a failing
source becomes a :class:`ConvertFailure` (file, stream, topic, time, message) while the others
go on, and leaves no output behind. Progress comes back to the caller's process through a queue.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2

from mitas_data.errors import MitasError, UsageError

from .rosbag import ConvertOptions, ConvertResult, convert_bag_episodes
from .split import is_episode_target
from .topicmap import TopicMap

#: Suffixes taken as event files while ``.eventfiles`` cannot be imported (then refused).
_FALLBACK_EVENT_SUFFIXES = (".aedat4", ".raw", ".dat", ".h5", ".hdf5", ".npz")
#: Episode numbers of a split source start at ``source index × this``.
SPLIT_INDEX_STRIDE = 1000


def event_file_suffixes() -> tuple[str, ...]:
    """Suffixes :func:`convert_many` sends to the event-file converter."""
    try:
        from .eventfiles import EVENT_FILE_SUFFIXES
    except ImportError:
        return _FALLBACK_EVENT_SUFFIXES
    return tuple(EVENT_FILE_SUFFIXES)


def is_event_file(path: Path) -> bool:
    """Whether ``path`` is an event file (by suffix) rather than a bag."""
    return path.is_file() and path.suffix.lower() in event_file_suffixes()


def source_paths(paths: Iterable[Path]) -> list[Path]:
    """Expand arguments: ``.bag`` files, ROS 2 bag folders and event files as given; other
    folders into the bags and event files they hold (sorted)."""
    out: list[Path] = []
    suffixes = event_file_suffixes()
    for p in map(Path, paths):
        if p.is_dir() and not (p / "metadata.yaml").exists():
            bags = [b for b in p.rglob("*.bag") if b.is_file()]
            ros2 = [m.parent for m in p.rglob("metadata.yaml")]
            inside = {b for r in ros2 for b in r.rglob("*")}
            events = [
                f
                for f in p.rglob("*")
                if f.is_file() and f.suffix.lower() in suffixes and f not in inside
            ]
            found = sorted({*bags, *ros2, *events})
            if not found:
                raise UsageError(f"no bags or event files under {p}")
            out += found
        elif not p.exists():
            raise UsageError("no such bag or event file", path=p)
        else:
            out.append(p)
    return out


def episode_name(source: Path) -> str:
    """Output name of a source: its stem (``run3.bag`` → ``run3.mcap``, folder ``run3/`` too)."""
    return (source.name if source.is_dir() else source.stem) + ".mcap"


@dataclass(frozen=True, slots=True)
class EventFileOptions:
    """Options for event-file sources: image streams (stream → file) and the sensor size."""

    images: Mapping[str, Path] | None = None
    sensor_size: tuple[int, int] | None = None


@dataclass(frozen=True, slots=True)
class ConvertFailure:
    """A source that could not be converted: where and why."""

    path: Path
    message: str
    stream: str | None = None
    topic: str | None = None
    time_ns: int | None = None
    hint: str | None = None

    def render(self) -> str:
        """``stream S (topic T) at 12.345 s: message`` (without the file)."""
        where = []
        if self.stream is not None:
            where.append(f"stream {self.stream}" + (f" (topic {self.topic})" if self.topic else ""))
        if self.time_ns is not None:
            where.append(f"at {self.time_ns / 1e9:.3f} s")
        return (" ".join(where) + ": " if where else "") + self.message


@dataclass(frozen=True, slots=True)
class BatchResult:
    """Episodes written (in source order) and the sources that failed."""

    results: list[ConvertResult] = field(default_factory=list)
    failures: list[ConvertFailure] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every source converted and every episode is valid."""
        return not self.failures and all(not r.problems for r in self.results)


@dataclass(frozen=True, slots=True)
class Progress:
    """A progress report: messages (bags) or events (event files) done in one source."""

    index: int
    source: Path
    done: int
    total: int | None
    finished: bool = False


@dataclass(frozen=True, slots=True)
class _Task:
    index: int
    source: Path
    out: Path
    tmap: TopicMap
    options: ConvertOptions
    events: EventFileOptions


_QUEUE: Any = None  # the worker's progress queue (set by _init_worker)


def _init_worker(q: Any) -> None:
    """Worker start: the progress queue, and one OpenCV thread (the pool is the parallelism)."""
    global _QUEUE
    _QUEUE = q
    cv2.setNumThreads(1)


def _failure(task: _Task, err: BaseException) -> ConvertFailure:
    if isinstance(err, MitasError):
        message = err.message
        stream = err.stream
        so = task.tmap.streams.get(stream) if stream else None
        topic = so.topic if so is not None else None
        if topic is not None:
            message = message.removeprefix(f"topic {topic}: ")
        return ConvertFailure(
            task.source,
            message,
            stream=stream,
            topic=topic,
            time_ns=err.time_ns,
            hint=err.hint,
        )
    return ConvertFailure(task.source, f"unexpected error: {type(err).__name__}: {err}")


def _run(task: _Task, report: Callable[[Progress], None] | None = None) -> Any:
    """Convert one source; returns ``(results, failure)`` (picklable, no exception objects)."""

    def emit(done: int, total: int | None) -> None:
        p = Progress(task.index, task.source, done, total)
        if report is not None:
            report(p)
        elif _QUEUE is not None:
            _QUEUE.put(p)

    try:
        if is_event_file(task.source):
            try:
                from .eventfiles import convert_event_file
            except ImportError as err:
                raise UsageError(
                    "event files need mitas_data.convert.eventfiles", path=task.source
                ) from err
            r = convert_event_file(
                task.source,
                task.out,
                images=task.events.images,
                sensor_size=task.events.sensor_size,
                overwrite=task.options.overwrite,
                episode_index=task.options.episode_index,
                on_events=lambda n: emit(n, None),
            )
            return [r], None
        results = convert_bag_episodes(
            task.source,
            task.out,
            task.tmap,
            options=task.options,
            on_message=lambda done, total: emit(done, total),
        )
        return results, None
    except Exception as err:  # one bad source must not stop the others
        return [], _failure(task, err)


def _tasks(
    sources: Sequence[Path],
    out_dir: Path,
    tmap: TopicMap,
    options: ConvertOptions,
    events: EventFileOptions,
) -> list[_Task]:
    names = [episode_name(s) for s in sources]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise UsageError(f"several sources would become {', '.join(dupes)}")
    has_bags = any(not is_event_file(s) for s in sources)
    if has_bags and not tmap.streams:
        raise UsageError(
            "no streams mapped", hint="give --topic STREAM=TOPIC or --map; see --inspect"
        )
    stride = SPLIT_INDEX_STRIDE if options.splits else 1
    if is_episode_target(out_dir):  # -o run3.mcap: that one file
        if len(sources) != 1 or options.splits:
            what = f"{len(sources)} sources" if len(sources) != 1 else "a split source"
            raise UsageError(
                f"{out_dir} names one episode file, but {what} make several episodes",
                hint="give an output folder",
            )
        return [_Task(0, sources[0], out_dir, tmap, options, events)]
    return [
        _Task(i, src, out_dir / name, tmap, replace(options, episode_index=i * stride), events)
        for i, (src, name) in enumerate(zip(sources, names, strict=True))
    ]


def default_jobs() -> int:
    """``min(4, CPUs)``."""
    return max(1, min(4, os.cpu_count() or 1))


def convert_many(
    sources: Sequence[Path],
    out_dir: Path,
    tmap: TopicMap,
    *,
    options: ConvertOptions | None = None,
    events: EventFileOptions | None = None,
    jobs: int | None = None,
    on_progress: Callable[[Progress], None] | None = None,
) -> BatchResult:
    """Convert every source into ``out_dir`` (one episode each, or several when splitting).

    Args:
        sources: bags (``.bag`` files, ROS 2 bag folders) and event files.
        out_dir: output folder; episode ``k`` of the sources is numbered ``k`` (split: k × 1000
            + segment). A path ending in ``.mcap`` (not a folder) is the episode file of a
            single source that is not split.
        tmap: streams of the bags.
        options: conversion options (``episode_index`` is set per source).
        events: options of event-file sources.
        jobs: worker processes (default :func:`default_jobs`); 1 converts in this process.
        on_progress: called in this process with :class:`Progress` reports.
    """
    opts = options or ConvertOptions()
    tasks = _tasks(list(sources), Path(out_dir), tmap, opts, events or EventFileOptions())
    n_jobs = min(jobs or default_jobs(), len(tasks))
    if n_jobs < 1:
        raise UsageError("nothing to convert")
    outcomes: dict[int, tuple[list[ConvertResult], ConvertFailure | None]] = {}

    def finished(task: _Task, outcome: Any) -> None:
        outcomes[task.index] = outcome
        if on_progress is not None:
            on_progress(Progress(task.index, task.source, 0, None, finished=True))

    if n_jobs == 1:
        for task in tasks:
            finished(task, _run(task, on_progress))
    else:
        ctx = mp.get_context("spawn")  # no fork of a threaded parent
        q = ctx.Queue()
        with ProcessPoolExecutor(
            max_workers=n_jobs, mp_context=ctx, initializer=_init_worker, initargs=(q,)
        ) as pool:
            futures: dict[Future[Any], _Task] = {pool.submit(_run, t): t for t in tasks}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                _drain(q, on_progress)
                for f in done:
                    task = futures[f]
                    try:
                        outcome = f.result()
                    except Exception as err:  # a worker died (killed, out of memory)
                        outcome = ([], _failure(task, err))
                    finished(task, outcome)
            _drain(q, on_progress)
    results = [r for i in sorted(outcomes) for r in outcomes[i][0]]
    failures = [bad for i in sorted(outcomes) if (bad := outcomes[i][1]) is not None]
    return BatchResult(results, failures)


def _drain(q: Any, on_progress: Callable[[Progress], None] | None) -> None:
    while True:
        try:
            p = q.get_nowait()
        except queue.Empty:
            return
        if on_progress is not None:
            on_progress(p)
