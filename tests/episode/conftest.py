"""Synthetic episodes for the episode-library tests, written with the public writer API."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Message
from mcap.writer import Writer as McapWriter

from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, EpisodeWriter, SensorInfo

T0 = 1_700_000_000_000_000_000
RATES = {
    "wrist": 25.0,
    "gelsight": 25.0,
    "evetac": 1000.0,
    "evetac_frames": 200.0,
    "ee_pose": 15.0,
    "action": 15.0,
    "gripper": 15.0,
}
SIZES = {"wrist": (48, 64), "gelsight": (30, 40), "evetac": (30, 40), "evetac_frames": (30, 40)}


@dataclass
class Written:
    """Everything a synthetic episode holds, to compare a read-back against."""

    path: Path
    times: dict[str, list[int]] = field(default_factory=dict)
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    events: list[np.ndarray] = field(default_factory=list)
    poses: list[tuple[np.ndarray, float]] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    gripper: list[tuple[float, float, bool]] = field(default_factory=list)
    references: dict[str, np.ndarray] = field(default_factory=dict)

    def all_events(self) -> np.ndarray:
        return np.concatenate(self.events) if self.events else np.zeros(0, EVENT_DTYPE)


def _ticks(rate: float, duration_s: float, start_s: float = 0.0) -> list[int]:
    n = round(duration_s * rate)
    return [T0 + round((start_s + i / rate) * 1e9) for i in range(n)]


def write_synthetic(
    path: Path,
    *,
    duration_s: float = 2.0,
    seed: int = 0,
    streams: Iterable[str] = tuple(RATES),
    rates: dict[str, float] | None = None,
    declared: dict[str, float] | None = None,
    spans: dict[str, tuple[float, float]] | None = None,
    skip: dict[str, tuple[float, float]] | None = None,
    events_per_packet: int = 20,
    **writer_kwargs: Any,
) -> Written:
    """Write an episode with every stream at its rate; returns what was written.

    ``rates`` overrides the actual rate, ``declared`` the declared one, ``spans`` gives a
    stream's (start_s, end_s), ``skip`` drops a stream's messages in (from_s, to_s).
    """
    rng = np.random.default_rng(seed)
    actual = {**RATES, **(rates or {})}
    decl = {**RATES, **(declared or {})}
    streams = list(streams)
    sensors = {
        s: SensorInfo(
            f"model-{s}", "sn-1", SIZES.get(s, (0, 0))[1], SIZES.get(s, (0, 0))[0], decl[s]
        )
        for s in streams
    }
    info = EpisodeInfo(
        task="synthetic", episode_index=3, operator="test", robot="sim-4dof", rig="test"
    )
    out = Written(path)
    with EpisodeWriter(path, info=info, sensors=sensors, **writer_kwargs) as w:
        for sensor in ("gelsight", "evetac"):
            if sensor in streams:
                h, wd = SIZES[sensor]
                shape = (h, wd, 3) if sensor == "gelsight" else (h, wd)
                ref = rng.integers(0, 256, shape, dtype=np.uint8)
                w.add_reference(sensor, ref)
                out.references[sensor] = ref
        plan: list[tuple[int, str]] = []
        for s in streams:
            lo, hi = (spans or {}).get(s, (0.0, duration_s))
            ticks = _ticks(actual[s], hi - lo, lo)
            if skip and s in skip:
                a, b = skip[s]
                ticks = [t for t in ticks if not (T0 + a * 1e9 <= t < T0 + b * 1e9)]
            plan.extend((t, s) for t in ticks)
        for t, s in sorted(plan):
            out.times.setdefault(s, []).append(t)
            if s in ("wrist", "gelsight"):
                h, wd = SIZES[s]
                if s == "wrist":  # smooth image so JPEG stays close
                    yy, xx = np.mgrid[0:h, 0:wd]
                    img = np.stack([xx * 3, yy * 4, (xx + yy) * 2 + len(out.times[s])], -1) % 256
                    img = img.astype(np.uint8)
                else:
                    img = rng.integers(0, 256, (h, wd, 3), dtype=np.uint8)
                out.images.setdefault(s, []).append(img)
                w.write_image(s, t, img)
            elif s == "evetac_frames":
                img = rng.integers(0, 256, SIZES[s], dtype=np.uint8)
                out.images.setdefault(s, []).append(img)
                w.write_image(s, t, img)
            elif s == "evetac":
                n = int(rng.integers(0, 2 * events_per_packet + 1))
                ev = np.zeros(n, EVENT_DTYPE)
                ev["t"] = t + np.sort(rng.integers(0, 1000, n)) * 1000  # µs resolution
                ev["x"] = rng.integers(0, SIZES["evetac"][1], n)
                ev["y"] = rng.integers(0, SIZES["evetac"][0], n)
                ev["p"] = rng.integers(0, 2, n)
                out.events.append(ev)
                w.write_events(t, ev)
            elif s == "ee_pose":
                pos, yaw = rng.normal(size=3), float(rng.uniform(-3, 3))
                out.poses.append((pos, yaw))
                w.write_pose(t, position_m=pos, yaw_rad=yaw)
            elif s == "action":
                a = rng.normal(size=4) * 0.01
                out.actions.append(a)
                w.write_action(t, a)
            elif s == "gripper":
                g = (float(rng.uniform(0, 0.08)), float(rng.uniform(0, 20)), bool(rng.integers(2)))
                out.gripper.append(g)
                w.write_gripper(t, width_m=g[0], force_n=g[1], closed=g[2])
        w.set_outcome(success=True)
    return out


def rewrite(
    src: Path,
    dst: Path,
    *,
    profile: str | None = None,
    metadata: Callable[[str, dict[str, str]], dict[str, str] | None] | None = None,
    message: Callable[[str, Message], Message | None] | None = None,
) -> Path:
    """Copy an MCAP file record by record with the Python mcap library, altering on the way.

    Used to craft files our own writer refuses to produce (bad times, foreign profile, ...).
    """
    with open(src, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None
        with open(dst, "wb") as g:
            w = McapWriter(g)
            w.start(profile=header.profile if profile is None else profile, library=header.library)
            schema_ids = {
                sid: w.register_schema(s.name, s.encoding, s.data)
                for sid, s in summary.schemas.items()
            }
            chan_ids = {
                cid: w.register_channel(
                    c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata
                )
                for cid, c in summary.channels.items()
            }
            topics = {
                cid: c.metadata.get("mitas.stream", c.topic) for cid, c in summary.channels.items()
            }
            for rec in reader.iter_metadata():
                data = dict(rec.metadata)
                new = metadata(rec.name, data) if metadata else data
                if new is not None:
                    w.add_metadata(rec.name, new)
            for att in reader.iter_attachments():
                w.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
            for _schema, channel, msg in reader.iter_messages(log_time_order=False):
                out = message(topics[channel.id], msg) if message else msg
                if out is not None:
                    w.add_message(
                        chan_ids[channel.id], out.log_time, out.data, out.publish_time, out.sequence
                    )
            w.finish()
    return dst


@pytest.fixture(scope="session")
def good_episode(tmp_path_factory: pytest.TempPathFactory) -> Written:
    return write_synthetic(tmp_path_factory.mktemp("good") / "ep.mcap", duration_s=3.0)
