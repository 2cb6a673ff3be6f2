"""Log one episode file into a Rerun recording, stream by stream, one time slice at a time.

Entities, under ``/<episode>`` (the file's stem), all on the timeline ``time`` (duration since
the episode's first message; images and poses at their publish times, events at their own):

============================  ======================================================  ===========
entity                        content                                                 logged as
============================  ======================================================  ===========
``wrist``                     wrist RGB, the file's JPEG bytes as they are            EncodedImage
``gelsight/raw``              GelSight RGB, lossless                                  Image
``gelsight/difference``       128 + 2·(GelSight − no-contact reference), JPEG         EncodedImage
``evetac/frames``             integrated event image (mono, 127 = no event)           Image
``evetac/events/on|off``      raw events in bins of ``event_bin_ns`` (pixel coords)   Points2D
``evetac/events/reference``   the gel at rest (static), under the events              Image
``evetac/activation``         L1 distance to the base image (grey levels per pixel)   Scalars
``robot/ee``                  end-effector pose (m, base frame) + axes                Transform3D
``robot/trajectory``          the whole end-effector path (static)                    LineStrips3D
``action/translation``        dx, dy, dz (mm, end-effector frame)                     Scalars
``action/yaw``                dyaw (deg)                                              Scalars
``gripper/width``             gripper opening (mm)                                    Scalars
``info``                      task, outcome, operator, file (static markdown)         TextDocument
============================  ======================================================  ===========

Images, scalars and poses go through ``send_columns`` (one call per stream and slice); the
ragged event batches too, partitioned per bin. Only one slice of one stream (``slice_ns`` of
log time) is decoded at a time, so memory does not grow with the episode's length.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from numpy.typing import NDArray

from mitas_data.episode import EpisodeReader
from mitas_data.episode.codec import MAX_EVENT_LOG_LAG_NS, MAX_PACKET_SPAN_NS
from mitas_data.functional.activation import (
    event_counts,
    frame_activation,
    gelsight_difference,
    period_edges,
)

TIMELINE = "time"
ON_COLOR = (64, 220, 64)
OFF_COLOR = (235, 64, 64)


@dataclass(frozen=True, kw_only=True, slots=True)
class VizConfig:
    """What ``mitas viz`` logs and how."""

    slice_ns: int = 10_000_000_000  # log time decoded at once per stream, ns
    event_bin_ns: int = 5_000_000  # raw events shown per point batch, ns (the 200 Hz frame period)
    event_trail_ns: int = 20_000_000  # the events view shows this much history, ns
    difference_gain: float = 2.0  # GelSight difference contrast
    difference_quality: int = 90  # JPEG quality of the GelSight difference images
    events: bool = True  # log raw events (the largest entity on event-rich episodes)


@dataclass(slots=True)
class LoggedEpisode:
    """What was logged for one episode: its entity ``prefix`` (``/name``), the ``path``, ``t0_ns``
    (log time of ``time`` = 0), and ``rows``: temporal rows per entity (relative to the prefix)."""

    prefix: str
    path: Path
    t0_ns: int
    duration_ns: int = 0
    rows: dict[str, int] = field(default_factory=dict)
    task: str = ""
    success: bool | None = None

    def add(self, entity: str, n: int) -> None:
        self.rows[entity] = self.rows.get(entity, 0) + int(n)


def entity_name(path: Path, taken: Iterable[str] = ()) -> str:
    """An entity path part for an episode file: its stem with unsafe characters as ``_``,
    made unique against ``taken`` with a ``_2``, ``_3``... suffix."""
    base = re.sub(r"[^A-Za-z0-9_\-]", "_", path.stem) or "episode"
    used = set(taken)
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    return name


def _time_column(times_ns: NDArray[np.int64], t0_ns: int) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, duration=(np.asarray(times_ns, np.int64) - t0_ns).view("m8[ns]"))


def _slices(ep: EpisodeReader, stream: str, slice_ns: int) -> list[tuple[int, int]]:
    """Half-open log-time slices covering the stream's messages."""
    info = ep.streams.get(stream)
    if info is None or info.count == 0:
        return []
    edges = period_edges(info.first_ns, info.last_ns + 1, slice_ns)
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges.tolist())]


def _image_format(frame: NDArray[np.uint8]) -> rr.components.ImageFormat:
    h, w = frame.shape[:2]
    if frame.ndim == 2:
        return rr.components.ImageFormat(width=w, height=h, color_model="L", channel_datatype="U8")
    return rr.components.ImageFormat(width=w, height=h, color_model="RGB", channel_datatype="U8")


class EpisodeLogger:
    """Logs episodes into ``rec``; one instance per recording (keeps entity names unique)."""

    def __init__(self, rec: rr.RecordingStream, config: VizConfig | None = None) -> None:
        self.rec = rec
        self.config = config or VizConfig()

    # --- one episode ---------------------------------------------------------------------------

    def log(self, path: Path, name: str) -> LoggedEpisode:
        """Log the episode file ``path`` under ``/name``."""
        with EpisodeReader(path) as ep:
            out = LoggedEpisode(prefix=f"/{name}", path=Path(path), t0_ns=ep.start_ns)
            out.duration_ns = ep.end_ns - ep.start_ns
            out.task, out.success = ep.info.task, ep.success
            self._info(ep, out)
            if ep.has("wrist"):
                self._wrist(ep, out)
            if ep.has("gelsight"):
                self._gelsight(ep, out)
            frames = ep.has("evetac_frames") and ep.streams["evetac_frames"].count > 0
            if frames:
                self._event_frames(ep, out)
            if ep.has("evetac") and (self.config.events or not frames):
                self._events(ep, out, activation=not frames)
            if ep.has("ee_pose"):
                self._poses(ep, out)
            if ep.has("action"):
                self._actions(ep, out)
            if ep.has("gripper"):
                self._gripper(ep, out)
        return out

    def _send(
        self, out: LoggedEpisode, entity: str, times: NDArray[np.int64], columns: object
    ) -> None:
        if len(times) == 0:
            return
        self.rec.send_columns(
            f"{out.prefix}/{entity}",
            indexes=[_time_column(times, out.t0_ns)],
            columns=columns,  # type: ignore[arg-type]
        )
        out.add(entity, len(times))

    def _static(self, out: LoggedEpisode, entity: str, data: object) -> None:
        self.rec.log(f"{out.prefix}/{entity}", data, static=True)  # type: ignore[arg-type]

    def _info(self, ep: EpisodeReader, out: LoggedEpisode) -> None:
        outcome = {True: "success", False: "failure", None: "unknown"}[ep.success]
        i = ep.info
        lines = [
            f"# {i.task} — {outcome}",
            "",
            f"* file: `{ep.path.name}`",
            f"* episode index: {i.episode_index}",
            f"* operator: {i.operator}, robot: {i.robot}, rig: {i.rig}",
            f"* duration: {out.duration_ns / 1e9:.2f} s, start (log time): {out.t0_ns} ns",
            "* streams: " + ", ".join(f"{s} ({v.count})" for s, v in ep.streams.items() if v.count),
        ]
        self._static(out, "info", rr.TextDocument("\n".join(lines), media_type="text/markdown"))

    def _wrist(self, ep: EpisodeReader, out: LoggedEpisode) -> None:
        compressed = ep.schema_of("wrist") == "foxglove.CompressedImage"
        for a, b in _slices(ep, "wrist", self.config.slice_ns):
            if not compressed:
                self._raw_images(ep, out, "wrist", "wrist", a, b)
                continue
            times, blobs = [], []
            for m in ep.iter_messages("wrist", start_ns=a, end_ns=b):
                msg = CompressedImage.FromString(m.data)
                times.append(m.publish_time)
                blobs.append(msg.data)
            cols = rr.EncodedImage.columns(blob=blobs, media_type=["image/jpeg"] * len(blobs))
            self._send(out, "wrist", np.array(times, np.int64), cols)

    def _raw_images(
        self, ep: EpisodeReader, out: LoggedEpisode, stream: str, entity: str, a: int, b: int
    ) -> tuple[NDArray[np.int64], NDArray[np.uint8]]:
        times, frames = ep.read_images(stream, start_ns=a, end_ns=b)
        if len(times):
            if entity not in out.rows:
                self._static(out, entity, rr.Image.from_fields(format=_image_format(frames[0])))
            self._send(out, entity, times, rr.Image.columns(buffer=frames.reshape(len(frames), -1)))
        return times, frames

    def _gelsight(self, ep: EpisodeReader, out: LoggedEpisode) -> None:
        ref = ep.reference("gelsight")
        q = [int(cv2.IMWRITE_JPEG_QUALITY), int(self.config.difference_quality)]
        for a, b in _slices(ep, "gelsight", self.config.slice_ns):
            times, frames = self._raw_images(ep, out, "gelsight", "gelsight/raw", a, b)
            if ref is None or len(times) == 0 or frames.shape[1:] != ref.shape:
                continue
            diff = gelsight_difference(frames, ref, gain=self.config.difference_gain)
            blobs = [cv2.imencode(".jpg", d[..., ::-1], q)[1].tobytes() for d in diff]
            cols = rr.EncodedImage.columns(blob=blobs, media_type=["image/jpeg"] * len(blobs))
            self._send(out, "gelsight/difference", times, cols)

    def _event_frames(self, ep: EpisodeReader, out: LoggedEpisode) -> None:
        for a, b in _slices(ep, "evetac_frames", self.config.slice_ns):
            times, frames = self._raw_images(ep, out, "evetac_frames", "evetac/frames", a, b)
            if len(times):
                act = frame_activation(frames)
                self._send(out, "evetac/activation", times, rr.Scalars.columns(scalars=act))
        if "evetac/activation" in out.rows:
            self._static(
                out,
                "evetac/activation",
                rr.SeriesLines(names=["L1 to base image"], colors=[(255, 170, 0)]),
            )

    def _events(self, ep: EpisodeReader, out: LoggedEpisode, *, activation: bool) -> None:
        ref = ep.reference("evetac")
        if ref is not None:
            self._static(out, "evetac/events/reference", rr.Image(ref, draw_order=-10.0))
        self._static(out, "evetac/events/on", rr.Points2D.from_fields(colors=[ON_COLOR], radii=1.0))
        self._static(
            out, "evetac/events/off", rr.Points2D.from_fields(colors=[OFF_COLOR], radii=1.0)
        )
        info = ep.streams["evetac"]
        if info.count == 0:
            return
        period = int(self.config.event_bin_ns)
        first, last = _event_span(ep)
        t_start = first // period * period
        stop = t_start + -(-(last + 1 - t_start) // period) * period  # no empty bins after
        step = -(-int(self.config.slice_ns) // period) * period  # slices of whole bins
        cuts = period_edges(t_start, stop, step)
        cuts[-1] = stop
        for lo, hi in zip(cuts[:-1].tolist(), cuts[1:].tolist(), strict=True):
            events = ep.read_events(start_ns=lo, end_ns=hi)
            edges = period_edges(lo, hi, period)
            stamps = edges[1:] - 1  # a batch is shown at the end of its bin
            for polarity, entity in ((1, "evetac/events/on"), (0, "evetac/events/off")):
                sel = events[events["p"] == polarity]
                counts = event_counts(sel["t"], edges)
                pos = np.empty((len(sel), 2), np.float32)
                pos[:, 0] = sel["x"]
                pos[:, 1] = sel["y"]
                cols = rr.Points2D.columns(positions=pos).partition(counts)
                self._send(out, entity, stamps, cols)
            if activation:
                n = event_counts(events["t"], edges).astype(np.float64)
                self._send(out, "evetac/activation", stamps, rr.Scalars.columns(scalars=n))
        if activation:
            self._static(
                out,
                "evetac/activation",
                rr.SeriesLines(names=[f"events per {period / 1e6:g} ms"], colors=[(255, 170, 0)]),
            )

    def _poses(self, ep: EpisodeReader, out: LoggedEpisode) -> None:
        poses = ep.read_poses()
        if len(poses.times) == 0:
            return
        self._static(out, "robot/ee", rr.TransformAxes3D(0.02))
        self._static(out, "robot/ee/tip", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.004))
        cols = rr.Transform3D.columns(translation=poses.position, quaternion=poses.orientation)
        self._send(out, "robot/ee", poses.times, cols)
        self._static(out, "robot/trajectory", rr.LineStrips3D([poses.position], radii=0.001))

    def _actions(self, ep: EpisodeReader, out: LoggedEpisode) -> None:
        acts = ep.read_actions()
        self._static(
            out,
            "action/translation",
            rr.SeriesLines(
                names=["dx mm", "dy mm", "dz mm"],
                colors=[(230, 60, 60), (60, 180, 60), (60, 110, 230)],
            ),
        )
        self._static(out, "action/yaw", rr.SeriesLines(names=["dyaw deg"], colors=[(180, 90, 200)]))
        self._send(
            out,
            "action/translation",
            acts.times,
            rr.Scalars.columns(scalars=acts.delta[:, :3] * 1e3),
        )
        self._send(
            out, "action/yaw", acts.times, rr.Scalars.columns(scalars=np.degrees(acts.delta[:, 3]))
        )

    def _gripper(self, ep: EpisodeReader, out: LoggedEpisode) -> None:
        g = ep.read_gripper()
        self._static(
            out, "gripper/width", rr.SeriesLines(names=["width mm"], colors=[(120, 120, 120)])
        )
        self._send(out, "gripper/width", g.times, rr.Scalars.columns(scalars=g.width * 1e3))
        if len(g.force) and np.isfinite(g.force).any():
            self._send(out, "gripper/force", g.times, rr.Scalars.columns(scalars=g.force))


def _event_span(ep: EpisodeReader) -> tuple[int, int]:
    """(first, last) event time, ns, read from the stream's first and last second only: a
    packet's stamp lies within ``MAX_EVENT_LOG_LAG_NS`` of its log time and its events within
    ``MAX_PACKET_SPAN_NS`` after the stamp. An episode without events near its ends uses its
    first and last log time."""
    info = ep.streams["evetac"]
    reach = MAX_EVENT_LOG_LAG_NS + MAX_PACKET_SPAN_NS
    head = ep.read_events(
        start_ns=info.first_ns - MAX_EVENT_LOG_LAG_NS, end_ns=info.first_ns + reach
    )
    tail = ep.read_events(start_ns=info.last_ns - reach)
    first = int(head["t"].min()) if len(head) else info.first_ns
    last = int(tail["t"].max()) if len(tail) else info.last_ns
    return min(first, last), max(first, last)
