"""The recording loop of a real (or dry-run) rig: ``mitas record --rig FILE.toml``.

Threads: one per source (``read`` → its bounded queue), one writer (every queue → the
:class:`~mitas_data.episode.EpisodeWriter`, which flushes a chunk every second of wall time),
and the control loop in the calling thread (robot pose → teleop → clipped delta → robot, at
the control rate). All times come from one :class:`~.base.HostClock`, fixed per episode.

Nothing is dropped silently: a sample that finds its queue full is counted per stream
(``queue``), and so are frames the sensor side lost (``sensor``: camera frames skipped, late
events); both go into the episode's ``mitas.outcome`` record (``dropped.<stream>``,
``dropped_queue.<stream>``, ``dropped_sensor.<stream>``) and the returned report. Deltas beyond
the rig's limits are clipped and counted (``clipped.action``), control steps that started more
than a period late too (``late_steps``).

Ctrl-C (SIGINT) finishes the current episode cleanly and stops; a second Ctrl-C aborts at once
(the ``.partial`` file is then recoverable with ``mitas recover``).
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import queue
import re
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.functional.actions import MAX_STEP_M, MAX_STEP_RAD, clip_delta

from ..episode import EpisodeInfo, EpisodeWriter, SensorInfo, partial_path
from ..episode.codec import bounded_log_time
from ..errors import MitasError, OutputExistsError, UsageError
from .base import HostClock, RobotState, Sample, Source
from .config import RigConfig
from .robot import build_robot
from .sources import build_source
from .teleop import KeyInput, build_teleop

_EPISODE_RE = re.compile(r"^episode_(\d{6})\.mcap(\.partial)?$")


@dataclass(frozen=True, slots=True)
class StreamStats:
    """One stream of one episode: samples the source produced, messages written, samples
    dropped because the queue was full (``produced = written + dropped_queue``) or lost on the
    sensor side before they were produced."""

    written: int
    produced: int = 0
    dropped_queue: int = 0
    dropped_sensor: int = 0

    @property
    def dropped(self) -> int:
        return self.dropped_queue + self.dropped_sensor


@dataclass(frozen=True, slots=True)
class RigEpisode:
    """One recorded (or discarded) episode.

    Attributes:
        path: the finished file (None when discarded).
        index: episode index; success: the outcome (None = unknown).
        duration_s: wall time recorded; stop_reason: ``duration``, ``key``, ``interrupted``,
            ``robot_done`` or ``sources_finished``.
        streams: per stream, written and dropped counts.
        queue_peak: per source, the highest fill of its queue (fraction of its size).
        clipped: actions clipped to the rig's limits; late_steps: control steps > 1 period late.
        writer_cpu_s: CPU time of the writer thread, s.
    """

    path: Path | None
    index: int
    success: bool | None
    duration_s: float
    stop_reason: str
    streams: dict[str, StreamStats] = field(default_factory=dict)
    queue_peak: dict[str, float] = field(default_factory=dict)
    clipped: int = 0
    late_steps: int = 0
    writer_cpu_s: float = 0.0
    discarded: bool = False

    def outcome_items(self) -> dict[str, str]:
        """The drop / clip figures as written into ``mitas.outcome``."""
        out = {"stop_reason": self.stop_reason, "clipped.action": str(self.clipped)}
        out["late_steps"] = str(self.late_steps)
        for s, st in sorted(self.streams.items()):
            out[f"dropped.{s}"] = str(st.dropped)
            out[f"dropped_queue.{s}"] = str(st.dropped_queue)
            out[f"dropped_sensor.{s}"] = str(st.dropped_sensor)
        return out


#: ``status(message)``: what the loop is doing (waiting for a key, recording, stopped).
StatusFn = Callable[[str], None]
#: ``observer(sample)``: called by the writer thread with every sample written.
Observer = Callable[[Sample], None]


class _Feed(threading.Thread):
    """One source's thread: ``read`` → bounded queue; counts what did not fit."""

    def __init__(self, source: Any, size: int, wake: threading.Event) -> None:
        super().__init__(name=f"mitas-src-{source.streams[0]}", daemon=True)
        self.source = source
        self.queue: queue.Queue[Sample] = queue.Queue(maxsize=size)
        self.size = size
        self.wake = wake
        self.stop = threading.Event()
        self.dropped: dict[str, int] = dict.fromkeys(source.streams, 0)
        self.produced: dict[str, int] = dict.fromkeys(source.streams, 0)
        self.peak = 0
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                for s in self.source.read():
                    self._put(s)
                self.wake.set()
        except BaseException as err:  # reported by the control loop, which stops the episode
            self.error = err
            self.wake.set()

    def offer(self, s: Sample) -> None:
        """Put a sample from the control loop (same accounting)."""
        self._put(s)
        self.wake.set()

    def _put(self, s: Sample) -> None:
        """Queue ``s``, or count it dropped when the queue is full."""
        self.produced[s.stream] = self.produced.get(s.stream, 0) + 1
        try:
            self.queue.put_nowait(s)
        except queue.Full:
            self.dropped[s.stream] = self.dropped.get(s.stream, 0) + 1
        self.peak = max(self.peak, self.queue.qsize())


class _ControlSource:
    """Stands in as the 'source' of the control loop's streams (pose, gripper, action)."""

    def __init__(self, streams: tuple[str, ...]) -> None:
        self.streams = streams
        self.device = "control loop"


class _WriterThread(threading.Thread):
    """The one writer: drains every queue into the episode file."""

    def __init__(
        self,
        writer: EpisodeWriter,
        feeds: list[_Feed],
        wake: threading.Event,
        *,
        observers: list[Observer],
        write_delay_s: float,
    ) -> None:
        super().__init__(name="mitas-writer", daemon=True)
        self.writer = writer
        self.feeds = feeds
        self.wake = wake
        self.observers = observers
        self.delay = write_delay_s
        self.finish = threading.Event()
        self.error: BaseException | None = None
        self.cpu_s = 0.0

    def run(self) -> None:
        t0 = time.thread_time()
        try:
            while True:
                n = 0
                for feed in self.feeds:
                    for _ in range(512):
                        try:
                            s = feed.queue.get_nowait()
                        except queue.Empty:
                            break
                        self._write(s)
                        n += 1
                if n == 0:
                    if self.finish.is_set():
                        break
                    self.wake.wait(0.005)
                    self.wake.clear()
        except BaseException as err:
            self.error = err
        finally:
            self.cpu_s = time.thread_time() - t0

    def _write(self, s: Sample) -> None:
        w = self.writer
        p = s.payload
        if s.stream == "evetac":
            # a receive lag beyond the format's bound (a stalled USB read) is clamped to it
            w.write_events(bounded_log_time(s.log_ns, s.publish_ns), p, publish_ns=s.publish_ns)
        elif s.stream in ("wrist", "gelsight", "evetac_frames"):
            w.write_image(s.stream, s.log_ns, p, publish_ns=s.publish_ns)
        elif s.stream == "ee_pose":
            w.write_pose(
                s.log_ns,
                position_m=p.position,
                orientation_xyzw=p.orientation,
                publish_ns=s.publish_ns,
            )
        elif s.stream == "gripper":
            w.write_gripper(s.log_ns, width_m=p.width_m, force_n=p.force_n, publish_ns=s.publish_ns)
        elif s.stream == "action":
            w.write_action(s.log_ns, p, publish_ns=s.publish_ns)
        for obs in self.observers:
            obs(s)
        if self.delay:
            time.sleep(self.delay)


@contextlib.contextmanager
def _sigint_finishes(flag: threading.Event) -> Iterator[None]:
    """First Ctrl-C sets ``flag`` (the episode finishes cleanly); a second one interrupts."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum: int, frame: Any) -> None:
        if flag.is_set():
            signal.signal(signal.SIGINT, previous)
            raise KeyboardInterrupt
        flag.set()

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def episode_file(out_dir: Path, index: int) -> Path:
    return out_dir / f"episode_{index:06d}.mcap"


def first_free_index(out_dir: Path) -> int:
    """One past the highest ``episode_NNNNNN.mcap[.partial]`` in ``out_dir`` (0 if none), so a
    new session appends to a dataset instead of overwriting it."""
    if not out_dir.is_dir():
        return 0
    found = [int(m.group(1)) for p in out_dir.iterdir() if (m := _EPISODE_RE.match(p.name))]
    return max(found, default=-1) + 1


@dataclass
class _Session:
    config: RigConfig
    out_dir: Path
    duration_s: float | None
    keys: KeyInput | None
    status: StatusFn
    interrupt: threading.Event
    observers: list[Observer]
    teleop: Any
    robot: Any
    operator: str
    write_delay_s: float
    overwrite: bool
    extra: dict[str, str]
    max_step_m: float
    max_step_rad: float
    quit: bool = False


def record_rig(
    config: RigConfig,
    out_dir: str | os.PathLike[str],
    *,
    episodes: int = 1,
    duration_s: float | None = None,
    keys: KeyInput | None = None,
    overwrite: bool = False,
    first_index: int | None = None,
    status: StatusFn | None = None,
    observers: Sequence[Observer] | None = None,
    teleop: Any = None,
    operator: str | None = None,
    extra: dict[str, str] | None = None,
    write_delay_s: float = 0.0,
    on_episode: Callable[[RigEpisode], None] | None = None,
) -> list[RigEpisode]:
    """Record up to ``episodes`` episodes from the rig of ``config`` into ``out_dir``.

    With ``keys`` (a terminal), each episode starts on ``space`` and ends on a control key (or
    after ``duration_s``); without, episodes run back to back for ``duration_s`` each (required
    then). ``teleop`` replaces the config's (e.g. a policy); ``write_delay_s`` slows the writer
    per message (for tests and benchmarks of the drop accounting). Files are
    ``episode_NNNNNN.mcap``, numbered from ``first_index`` (default: after the highest already
    in ``out_dir``, or from 0 with ``overwrite``).
    """
    if episodes < 1:
        raise UsageError(f"episodes must be >= 1, got {episodes}")
    if keys is None and duration_s is None:
        raise UsageError("without a terminal to press keys in, give --duration SECONDS per episode")
    if duration_s is not None and not duration_s > 0:
        raise UsageError(f"duration must be > 0 s, got {duration_s}")
    out = Path(out_dir)
    robot = build_robot(config.robot, task=config.task)
    lim_m = config.robot.get("max_step_m", float, MAX_STEP_M)
    lim_rad = config.robot.get("max_step_rad", float, MAX_STEP_RAD)
    config.robot.check_unknown()
    if teleop is None:
        teleop = build_teleop(config.teleop, robot=robot, base=config.base, keys=keys)
        config.teleop.check_unknown()
    session = _Session(
        config=config,
        out_dir=out,
        duration_s=duration_s,
        keys=keys,
        status=status or (lambda _msg: None),
        interrupt=threading.Event(),
        observers=list(observers or []),
        teleop=teleop,
        robot=robot,
        operator=operator or teleop.operator,
        write_delay_s=write_delay_s,
        overwrite=overwrite,
        extra=dict(extra or {}),
        max_step_m=lim_m,
        max_step_rad=lim_rad,
    )
    obs = getattr(teleop, "observe", None)
    if obs is not None:
        session.observers.append(obs)
    index = first_free_index(out) if first_index is None and not overwrite else first_index or 0
    results: list[RigEpisode] = []
    with _sigint_finishes(session.interrupt):
        while len([r for r in results if not r.discarded]) < episodes:
            if session.interrupt.is_set() or session.quit:
                break
            # A full garbage collection stops every thread; on a large heap (a long session, a
            # loaded policy) it lasts long enough to open gaps in the streams. Collect before
            # the episode and freeze what exists, so that collections during the episode only
            # scan what it allocates.
            gc.collect()
            gc.freeze()
            try:
                if keys is not None and not _wait_for_start(session):
                    break
                ep = _record_episode(session, index)
            finally:
                gc.unfreeze()
            results.append(ep)
            if on_episode is not None:
                on_episode(ep)
            if not ep.discarded:
                index += 1
    return results


def _wait_for_start(s: _Session) -> bool:
    assert s.keys is not None
    s.status("press space to start an episode, q to quit")
    while not s.interrupt.is_set():
        cmd = s.keys.control(timeout=0.1)
        if cmd == "toggle":
            return True
        if cmd == "quit":
            return False
    return False


def _sensor_table(
    sources: list[Source], robot: Any, operator: str, rate: float
) -> dict[str, SensorInfo]:
    infos: dict[str, SensorInfo] = {}
    for src in sources:
        infos.update(src.sensor_infos())
    infos["ee_pose"] = SensorInfo(robot.model, robot.device, 0, 0, rate)
    infos["action"] = SensorInfo(operator, "", 0, 0, rate)
    infos["gripper"] = SensorInfo(f"{robot.model} gripper", robot.device, 0, 0, rate)
    return infos


def _record_episode(s: _Session, index: int) -> RigEpisode:
    cfg = s.config
    clock = HostClock()
    sources = [build_source(sc, base=cfg.base) for sc in cfg.sources]
    opened: list[Source] = []
    path = episode_file(s.out_dir, index)
    if not s.overwrite:
        for p in (path, partial_path(path)):
            if p.exists():
                raise OutputExistsError("episode exists", path=p, hint="pass --overwrite")
    try:
        s.robot.open(clock)
        for src in sources:
            src.open(clock)
            opened.append(src)
        s.teleop.open()
        try:
            return _run(s, index, path, clock, sources)
        finally:
            s.teleop.close()
    finally:
        for src in opened:
            with contextlib.suppress(Exception):
                src.close()
        with contextlib.suppress(Exception):
            s.robot.close()


def _run(
    s: _Session, index: int, path: Path, clock: HostClock, sources: list[Source]
) -> RigEpisode:
    cfg = s.config
    rate = cfg.control_rate_hz
    infos = _sensor_table(sources, s.robot, s.operator, rate)
    calibration = dict(cfg.calibration)
    for src in sources:
        calibration.update(src.calibration())
    info = EpisodeInfo(
        task=cfg.task,
        episode_index=index,
        operator=s.operator,
        robot=s.robot.model,
        rig=cfg.name,
        control_rate_hz=rate,
        extra={**cfg.extra, **s.extra, "rig_config": cfg.path.name},
    )
    writer = EpisodeWriter(
        path,
        info=info,
        sensors=infos,
        calibration=calibration,
        overwrite=s.overwrite,
        jpeg_quality=cfg.jpeg_quality,
        flush_interval_s=cfg.flush_interval_s,
        flush_on_wall_time=True,
    )
    wake = threading.Event()
    feeds = []
    for src in sources:
        per_s = sum(infos[st].rate_hz for st in src.streams)
        feeds.append(_Feed(src, max(4, math.ceil(cfg.queue_s * per_s)), wake))
    control = _Feed(
        _ControlSource(("ee_pose", "gripper", "action")),
        max(4, math.ceil(cfg.queue_s * 3 * rate)),
        wake,
    )
    wt = _WriterThread(
        writer, [*feeds, control], wake, observers=s.observers, write_delay_s=s.write_delay_s
    )
    success: bool | None = None
    discard = False
    reason = "duration"
    clipped = late = 0
    try:
        for src in sources:
            for name, ref in src.references().items():
                writer.add_reference(name, ref)
        wt.start()
        for f in feeds:
            f.start()
        s.status(f"recording episode {index} ({path.name})")
        period = round(1e9 / rate)
        start = time.monotonic_ns()
        t_next = start
        while True:
            if s.keys is not None:
                cmd = s.keys.control()
                if cmd is not None:
                    reason = "key"
                    success = {"success": True, "failure": False}.get(cmd)
                    discard = cmd == "discard"
                    s.quit = cmd == "quit"
                    break
            if s.interrupt.is_set():
                reason = "interrupted"
                break
            if s.duration_s is not None and time.monotonic_ns() - start >= s.duration_s * 1e9:
                break
            if s.robot.done is not None:
                reason, success = "robot_done", bool(s.robot.done)
                break
            failed = next((f for f in feeds if f.error is not None), None)
            if failed is not None:
                raise failed.error  # type: ignore[misc]
            if wt.error is not None:
                raise wt.error
            if all(src.finished for src in sources):
                reason = "sources_finished"
                break
            wait = (t_next - time.monotonic_ns()) / 1e9
            if wait > 0:
                time.sleep(min(wait, 0.02))
                continue
            st: RobotState = s.robot.state()
            control.offer(Sample("ee_pose", st.t_ns, st.t_ns, st))
            if np.isfinite(st.width_m):
                control.offer(Sample("gripper", st.t_ns + 1, st.t_ns + 1, st))
            raw = s.teleop.action(st.t_ns, st)
            delta, was_clipped = clip_delta(raw, max_m=s.max_step_m, max_rad=s.max_step_rad)
            clipped += was_clipped
            t_a = max(clock.now(), st.t_ns + 2)
            s.robot.send(delta)
            control.offer(Sample("action", t_a, t_a, delta))
            t_next += period
            if time.monotonic_ns() > t_next + period:  # more than a period behind: resync
                late += 1
                t_next = time.monotonic_ns()
        duration = (time.monotonic_ns() - start) / 1e9
    except BaseException as err:
        _stop(feeds, wt)
        writer.abort(reason=f"{type(err).__name__}: {err}")
        raise
    _stop(feeds, wt)
    if wt.error is not None:
        writer.abort(reason=f"{type(wt.error).__name__}: {wt.error}")
        raise wt.error
    streams = {}
    for f in [*feeds, control]:
        drops = f.source.sensor_drops() if hasattr(f.source, "sensor_drops") else {}
        for name in f.produced:
            streams[name] = StreamStats(
                written=writer.counts.get(name, 0),
                produced=f.produced[name],
                dropped_queue=f.dropped.get(name, 0),
                dropped_sensor=drops.get(name, 0),
            )
    ep = RigEpisode(
        path=None if discard else path,
        index=index,
        success=success,
        duration_s=duration,
        stop_reason=reason,
        streams=streams,
        queue_peak={f.source.streams[0]: f.peak / f.size for f in [*feeds, control]},
        clipped=clipped,
        late_steps=late,
        writer_cpu_s=wt.cpu_s,
        discarded=discard,
    )
    if discard:
        writer.abort(reason="discarded")
        writer.partial.unlink(missing_ok=True)
        return ep
    writer.set_outcome(success=success, extra=ep.outcome_items())
    writer.close()
    return ep


def _stop(feeds: list[_Feed], wt: _WriterThread) -> None:
    for f in feeds:
        f.stop.set()
    for f in feeds:
        if f.ident is not None:
            f.join(timeout=5.0)
    wt.finish.set()
    wt.wake.set()
    if wt.ident is not None:
        wt.join()


__all__ = [
    "MitasError",
    "RigEpisode",
    "StreamStats",
    "episode_file",
    "first_free_index",
    "record_rig",
]
