"""Event-camera files (AEDAT4, Prophesee EVT2/EVT3 ``.raw`` and ``.dat``, HDF5, ``.npz``) →
mitas episodes, merged by time with image sources (and optionally poses).

The file is decoded in slices of about a million events (memory bounded by the slice, not the
file; ``.npz`` members are loaded whole). Events are written as the ``evetac`` stream in 1 ms
packets on whole-millisecond stamps (empty packets included, so the packet rate is 1 kHz), and
optionally integrated into ``evetac_frames`` at 200 Hz the way the Evetac software does.

Time alignment: the episode clock is the event file's clock. Files with relative times
(Prophesee, most HDF5/npz) put the episode start at file time zero; files with absolute times
(AEDAT4: µs since the Unix epoch; any first event after 2000-01-01) keep them, and the episode
starts at the first event. Image sources timed by fps or frame index start at the episode
start; sources with their own stamps (file names, npz times) are used as they are, so they
must be on the event file's clock (see :mod:`.formats.images`).

Bad input (corrupt or truncated file, missing columns, times going backwards, events off the
sensor) raises a :class:`~mitas_data.errors.DataError` naming the file and time; nothing is left
under the output name then (the writer's ``.partial`` file is removed).
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode import EpisodeInfo, EpisodeWriter, SensorInfo
from mitas_data.episode.spec import EVENT_DTYPE, EVENT_FRAME_NEUTRAL, EVENT_FRAME_STEP
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import DataError, MitasError

from .formats import CHUNK_EVENTS, READERS, Columns, EventSource, open_event_file, open_images
from .formats.base import OrderCheck
from .rosbag import ConvertResult
from .split import is_episode_target

#: Suffixes :func:`convert_event_file` reads.
EVENT_FILE_SUFFIXES: tuple[str, ...] = tuple(READERS)
#: Evetac packet length and integrated-frame period, ns.
PACKET_NS = 1_000_000
FRAME_NS = 5_000_000
#: First event times from this instant on (2000-01-01, ns) are taken as absolute Unix times.
ABSOLUTE_AFTER_NS = 946_684_800 * 1_000_000_000
#: Rate of actions derived from poses, Hz.
CONTROL_RATE_HZ = 15.0

# merge priority at equal times: poses and actions before images before events
_PRIO = {"ee_pose": 0, "action": 1, "gripper": 2, "wrist": 3, "gelsight": 4, "frames": 5}
_Item = tuple[int, int, str, Any]


def convert_event_file(
    path: Path,
    out: Path,
    *,
    images: Mapping[str, Path] | None = None,
    sensor_size: tuple[int, int] | None = None,
    overwrite: bool = False,
    poses: Path | None = None,
    event_frames: bool = False,
    episode_index: int = 0,
    task: str = "unknown",
    chunk_events: int = CHUNK_EVENTS,
    on_events: Callable[[int], None] | None = None,
) -> ConvertResult:
    """Convert one event file into the episode ``out/<stem>.mcap`` (or ``out`` itself when it
    names a ``.mcap`` file), validated afterwards.

    Args:
        path: the event file (see :data:`EVENT_FILE_SUFFIXES`).
        out: output folder, or the episode file (a path ending in ``.mcap`` that is not a
            folder).
        images: stream name (``wrist``, ``gelsight``, ``evetac_frames``) → video file, image
            folder or npz (see :mod:`.formats.images` for their timing).
        sensor_size: Evetac (width, height) px; default the file's own, else measured.
        overwrite: replace an existing episode.
        poses: optional npz of the end-effector trajectory: ``t_ns`` (or ``t_us``, ``t_s``),
            ``position`` (N, 3) m, ``yaw`` (N,) rad or ``orientation`` (N, 4) xyzw; optional
            ``gripper_width`` (N,) m; optional ``action`` (M, 4) with ``action_t_ns`` (M,),
            else actions are derived from the poses at 15 Hz.
        event_frames: also write ``evetac_frames`` (integrated images at 200 Hz).
        episode_index, task: written into the ``mitas.episode`` record.
        chunk_events: events decoded per slice.
        on_events: called with the number of events written so far after each slice.

    Returns:
        a :class:`ConvertResult`; ``problems`` lists what keeps the episode from being valid
        (e.g. the required streams the inputs did not supply).
    """
    path, out = Path(path), Path(out)
    t0 = time.perf_counter()
    src = open_event_file(path, chunk_events=chunk_events)
    size = sensor_size or src.info.sensor_size or _measure_size(src)
    chunks = _nonempty(src)
    try:
        first = next(chunks)
    except StopIteration:
        raise DataError("the file holds no events", path=path, stream="evetac") from None
    first_t = int(first[0][0])
    absolute = first_t >= ABSOLUTE_AFTER_NS
    start_ns = first_t if absolute else 0
    sources = [open_images(s, Path(p), start_ns=start_ns) for s, p in (images or {}).items()]
    traj = _load_poses(Path(poses)) if poses is not None else None

    sensors = {
        "evetac": SensorInfo(src.info.model or src.info.format, src.info.serial, *size, 1000.0)
    }
    if event_frames:
        sensors["evetac_frames"] = SensorInfo("integrated:evetac", "", *size, 1e9 / FRAME_NS)
    for s in sources:
        h, w = s.shape[:2]
        sensors[s.stream] = SensorInfo(s.path.name, "", w, h, s.rate_hz)
    if traj is not None:
        for name in ("ee_pose", "action", "gripper"):
            if name in traj:
                sensors[name] = SensorInfo(traj[name][2], "", 0, 0, _rate(traj[name][0]))
    info = EpisodeInfo(
        task=task,
        episode_index=episode_index,
        rig="eventfile",
        control_rate_hz=_rate(traj["action"][0]) if traj and "action" in traj else CONTROL_RATE_HZ,
        extra={
            "source": path.name,
            "source_format": src.info.format,
            "time_base": "unix" if absolute else "file",
        },
    )
    target = out if is_episode_target(out) else out / f"{path.stem}.mcap"
    writer = EpisodeWriter(target, info=info, sensors=sensors, overwrite=overwrite)
    events = _EventStream(path, size, event_frames=event_frames, on_events=on_events)
    streams: list[Iterable[_Item]] = [events.items(itertools.chain([first], chunks))]
    streams += [_image_items(s) for s in sources]
    if traj is not None:
        streams.append(_trajectory_items(traj))
    where = {s.stream: s.path for s in sources}
    if poses is not None:
        where.update(ee_pose=Path(poses), action=Path(poses), gripper=Path(poses))
    try:
        for t, _prio, kind, payload in heapq.merge(*streams, key=lambda i: (i[0], i[1])):
            _write(writer, kind, t, payload, where.get(kind, path))
        writer.set_outcome(success=None)
        writer.close()
    except BaseException as err:
        writer.abort(reason=str(err))
        writer.partial.unlink(missing_ok=True)
        if isinstance(err, MitasError) or not isinstance(err, Exception):
            raise
        raise DataError(f"cannot convert: {err}", path=path, stream="evetac") from err
    counts_in = {"evetac": events.count, **{s.stream: len(s.times) for s in sources}}
    if traj is not None:
        counts_in.update({k: len(v[0]) for k, v in traj.items() if k != "derived"})
    return ConvertResult(
        bag=path,
        path=target,
        bag_counts=counts_in,
        counts=dict(writer.counts),
        events=events.count,
        bytes_in=path.stat().st_size,
        seconds=time.perf_counter() - t0,
        problems=[p.render() for p in validate_episode(target)],
    )


# --- events -----------------------------------------------------------------------------------


def _nonempty(src: EventSource) -> Iterator[Columns]:
    for cols in src.chunks():
        if len(cols[0]):
            yield cols


def _measure_size(src: EventSource) -> tuple[int, int]:
    """Sensor size from the largest x and y (a first pass over the file)."""
    w = h = 0
    check = OrderCheck(src.path)
    for t, x, y, _p in _nonempty(src):
        check(t)
        w, h = max(w, int(x.max()) + 1), max(h, int(y.max()) + 1)
    if not w:
        raise DataError("the file holds no events", path=src.path, stream="evetac")
    return w, h


class _EventStream:
    """Slices of events → 1 ms packets (and 5 ms integrated frames), in time order."""

    def __init__(
        self,
        path: Path,
        size: tuple[int, int],
        *,
        event_frames: bool,
        on_events: Callable[[int], None] | None,
    ) -> None:
        self.path, self.size = path, size
        self.event_frames = event_frames
        self.on_events = on_events
        self.count = 0
        self.check = OrderCheck(path)

    def _events(self, cols: Columns) -> NDArray[np.void]:
        t, x, y, p = cols
        self.check(t)
        w, h = self.size
        for name, v, lim in (("x", x, w), ("y", y, h)):
            bad = np.flatnonzero(v >= lim)
            if bad.size:
                i = int(bad[0])
                raise DataError(
                    f"event {self.count + i} has {name} = {int(v[i])}, outside the sensor "
                    f"({w} x {h})",
                    path=self.path,
                    stream="evetac",
                    time_ns=int(t[i]),
                    hint="give the sensor size (sensor_size / --sensor-size)",
                )
        ev = np.empty(len(t), EVENT_DTYPE)
        ev["t"], ev["x"], ev["y"], ev["p"] = t, x, y, p
        self.count += len(t)
        return ev

    def items(self, chunks: Iterator[Columns]) -> Iterator[_Item]:
        carry = np.empty(0, EVENT_DTYPE)
        pending = np.empty(0, EVENT_DTYPE)  # events not yet in a finished frame
        slot: int | None = None  # start of the next packet
        frame_end: int | None = None
        for cols in chunks:
            ev = self._events(cols)
            ev = np.concatenate([carry, ev]) if len(carry) else ev
            if slot is None:
                slot = int(ev["t"][0]) // PACKET_NS * PACKET_NS
                frame_end = (int(ev["t"][0]) // FRAME_NS + 1) * FRAME_NS
            done = int(ev["t"][-1]) // PACKET_NS * PACKET_NS  # packets before this are complete
            out, carry = self._cut(ev, slot, done)
            if self.event_frames and frame_end is not None:
                pending = np.concatenate([pending, ev[: len(ev) - len(carry)]])
                frames, pending, frame_end = _frames(pending, frame_end, done, self.size)
                out = sorted(out + frames, key=lambda i: (i[0], i[1]))
            slot = done
            yield from out
            if self.on_events is not None:
                self.on_events(self.count)
        if slot is None:
            return
        end = (int(carry["t"][-1]) // PACKET_NS + 1) * PACKET_NS if len(carry) else slot
        out, _ = self._cut(carry, slot, end)
        if self.event_frames and frame_end is not None:
            pending = np.concatenate([pending, carry])
            frames, _, _ = _frames(pending, frame_end, end, self.size)
            out = sorted(out + frames, key=lambda i: (i[0], i[1]))
        yield from out

    @staticmethod
    def _cut(ev: NDArray[np.void], slot: int, done: int) -> tuple[list[_Item], NDArray[np.void]]:
        """Packets ``[s, s + 1 ms)`` for ``slot <= s < done`` and the events from ``done`` on."""
        starts = np.arange(slot, done, PACKET_NS, dtype=np.int64)
        cuts = np.searchsorted(ev["t"], np.append(starts, done))
        prio = len(_PRIO) + 1
        packets: list[_Item] = [
            (int(s), prio, "events", ev[cuts[i] : cuts[i + 1]]) for i, s in enumerate(starts)
        ]
        return packets, ev[cuts[-1] :] if len(cuts) else ev


def _frames(
    pending: NDArray[np.void], frame_end: int, done: int, size: tuple[int, int]
) -> tuple[list[_Item], NDArray[np.void], int]:
    """Integrated frames ending at ``frame_end, +5 ms, ... <= done`` (stamped at their end)."""
    if frame_end > done:
        return [], pending, frame_end
    from mitas_data.functional.events import integrate_frames

    ends = np.arange(frame_end, done + 1, FRAME_NS, dtype=np.int64)
    edges = np.r_[ends[0] - FRAME_NS, ends]
    imgs = integrate_frames(
        pending, edges, size[0], size[1], step=EVENT_FRAME_STEP, neutral=EVENT_FRAME_NEUTRAL
    )
    items: list[_Item] = [
        (int(e), _PRIO["frames"], "evetac_frames", imgs[i]) for i, e in enumerate(ends)
    ]
    keep = pending["t"] >= ends[-1]
    return items, pending[keep], int(ends[-1]) + FRAME_NS


# --- other sources ----------------------------------------------------------------------------


def _image_items(src: Any) -> Iterator[_Item]:
    prio = _PRIO.get(src.stream, _PRIO["frames"])
    for t, frame in src.frames():
        yield t, prio, src.stream, frame


Trajectory = dict[str, tuple[NDArray[np.int64], Any, str]]


def _times(z: Any, prefix: str, path: Path) -> NDArray[np.int64]:
    for key, scale in ((f"{prefix}t_ns", 1), (f"{prefix}t_us", 1000)):
        if key in z.files:
            return np.asarray(z[key]).astype(np.int64) * scale
    if f"{prefix}t_s" in z.files:
        return np.round(np.asarray(z[f"{prefix}t_s"], np.float64) * 1e9).astype(np.int64)
    raise DataError(f"no times {prefix}t_ns, {prefix}t_us or {prefix}t_s", path=path)


def _load_poses(path: Path) -> Trajectory:
    """The poses npz (see :func:`convert_event_file`) → stream → (times, values, model)."""
    from .messages import actions_from_poses, quaternion_yaw

    try:
        with np.load(path, allow_pickle=False) as z:
            t = _times(z, "", path)
            pos = np.asarray(z["position"], np.float64)
            if "yaw" in z.files:
                yaw = np.asarray(z["yaw"], np.float64)
            else:
                yaw = quaternion_yaw(np.asarray(z["orientation"], np.float64))
            out: Trajectory = {"ee_pose": (t, (pos, yaw), "poses:" + path.name)}
            if "gripper_width" in z.files:
                out["gripper"] = (t, np.asarray(z["gripper_width"], np.float64), path.name)
            if "action" in z.files:
                at = _times(z, "action_", path)
                out["action"] = (at, np.asarray(z["action"], np.float64), path.name)
    except DataError:
        raise
    except Exception as err:  # OSError, KeyError, ValueError, BadZipFile
        raise DataError(f"cannot read poses: {err}", path=path, stream="ee_pose") from err
    n = len(t)
    if pos.shape != (n, 3) or yaw.shape != (n,):
        raise DataError(
            f"poses need position (N, 3) and yaw (N,) for N = {n} times, got {pos.shape}, "
            f"{yaw.shape}",
            path=path,
            stream="ee_pose",
        )
    if "gripper" in out and out["gripper"][1].shape != (n,):
        raise DataError("gripper_width must be (N,)", path=path, stream="gripper")
    for name, (ts, _v, _m) in out.items():
        bad = np.flatnonzero(np.diff(ts) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise DataError(
                f"time {int(ts[i])} ns is not after the previous one ({int(ts[i - 1])} ns)",
                path=path,
                stream=name,
                time_ns=int(ts[i]),
            )
    if "action" not in out:
        try:
            ticks, acts = actions_from_poses(t, pos, yaw, rate_hz=CONTROL_RATE_HZ)
        except DataError as err:
            raise DataError(
                f"cannot derive actions: {err.message}", path=path, stream="action"
            ) from err
        out["action"] = (ticks, acts, "derived:ee_pose")
    elif out["action"][1].shape != (len(out["action"][0]), 4):
        raise DataError("action must be (M, 4) with M action times", path=path, stream="action")
    return out


def _series(name: str, t: NDArray[np.int64], values: Any) -> Iterator[_Item]:
    for i in range(len(t)):
        yield int(t[i]), _PRIO[name], name, values[i]


def _trajectory_items(traj: Trajectory) -> Iterator[_Item]:
    t, (pos, yaw), _m = traj["ee_pose"]
    parts = [_series("ee_pose", t, list(zip(pos, yaw, strict=True)))]
    parts += [_series(n, traj[n][0], traj[n][1]) for n in ("action", "gripper") if n in traj]
    yield from heapq.merge(*parts, key=lambda i: (i[0], i[1]))


def _rate(t: NDArray[np.int64]) -> float:
    span = int(t[-1] - t[0]) if len(t) > 1 else 0
    return (len(t) - 1) / (span / 1e9) if span > 0 else 1.0


def _write(w: EpisodeWriter, kind: str, t: int, payload: Any, source: Path) -> None:
    try:
        if kind == "events":
            w.write_events(t, payload)
        elif kind == "ee_pose":
            w.write_pose(t, position_m=payload[0], yaw_rad=float(payload[1]))
        elif kind == "action":
            w.write_action(t, payload)
        elif kind == "gripper":
            w.write_gripper(t, width_m=float(payload))
        else:
            w.write_image(kind, t, payload)
    except MitasError as err:
        if err.path != w.path:
            raise
        raise DataError(
            err.message, path=source, stream=err.stream or kind, time_ns=t, hint=err.hint
        ) from err
