"""Shared helpers of the ``bench/`` scripts: core pinning, best-of-N timing, synthetic rig data.

The synthetic rig produces what the paper's rig delivers to a recorder, at its real sizes and
rates: wrist RGB 640×480 at 25 Hz, GelSight Mini RGB 320×240 at 25 Hz, Evetac events in 1 ms
packets (bursty: near-quiet in free space, dense at contact), Evetac integrated event frames
160×120 at 200 Hz, and ee_pose / action / gripper at 15 Hz. Frames come from small pools made
up front so the timed loop measures the writer, not the generator.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np

from mitas_data.episode import EVENT_DTYPE, SensorInfo

T = TypeVar("T")

T0_NS = 1_765_000_000_000_000_000

RATES_HZ = {
    "wrist": 25.0,
    "gelsight": 25.0,
    "evetac": 1000.0,
    "evetac_frames": 200.0,
    "ee_pose": 15.0,
    "action": 15.0,
    "gripper": 15.0,
}
#: Image sizes (H, W); ``evetac`` is the DVXplorer Mini's pixel array the events live on.
SIZES_HW = {"wrist": (480, 640), "gelsight": (240, 320), "evetac": (480, 640)}
SIZES_HW["evetac_frames"] = (120, 160)


def pin_one_core() -> int | None:
    """Pin this process (and the threads it starts) to one CPU; returns it, None if unsupported."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


#: Timing clocks: ``wall`` (perf_counter) or ``cpu`` (this process's user + sys CPU time, which
#: other jobs on a shared machine do not inflate; the benchmarks are single-threaded).
CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
_clock: list[Callable[[], float]] = [time.perf_counter]


def set_clock(name: str) -> None:
    """Select the clock :func:`best_of` and :func:`now` use (``wall`` or ``cpu``)."""
    _clock[0] = CLOCKS[name]


def now() -> float:
    """The selected clock, in seconds."""
    return _clock[0]()


def best_of(repeat: int, fn: Callable[[], T]) -> tuple[float, T]:
    """Run ``fn`` ``repeat`` times (at least once); (best time in s, last result)."""
    t0 = now()
    result = fn()
    best = now() - t0
    for _ in range(repeat - 1):
        t0 = now()
        result = fn()
        best = min(best, now() - t0)
    return best, result


def sensors() -> dict[str, SensorInfo]:
    """Sensor records of the synthetic rig."""
    models = {
        "wrist": "synthetic RGB camera",
        "gelsight": "GelSight Mini (synthetic)",
        "evetac": "Evetac / DVXplorer Mini (synthetic)",
        "evetac_frames": "Evetac integrated frames (synthetic)",
    }
    out = {}
    for s, rate in RATES_HZ.items():
        h, w = SIZES_HW.get(s, (0, 0))
        out[s] = SensorInfo(models.get(s, "synthetic robot"), "bench", w, h, rate)
    return out


def _camera_frame(rng: np.random.Generator, h: int, w: int, k: int) -> np.ndarray:
    """Camera-like RGB: smooth scene, a moving object with edges, sensor noise (σ ≈ 2 DN)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([60 + 0.2 * xx, 80 + 0.25 * yy, 120 + 0.1 * (xx + yy)], -1)
    cx, cy, r = w * (0.2 + 0.01 * k), h * 0.5, min(h, w) / 6
    disc = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
    img[disc] = (200.0, 40.0, 40.0)
    img[(h // 3) : (h // 3 + 8), :] = 20.0  # a dark bar (edges)
    img += rng.normal(0, 2.0, img.shape).astype(np.float32)
    return np.clip(img, np.float32(0), np.float32(255)).astype(np.uint8)


def _gel_frame(rng: np.random.Generator, h: int, w: int, k: int) -> np.ndarray:
    """GelSight-like RGB: tinted gel, shaded imprint, dark marker dots, noise."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([150 + 0.05 * xx, 140 + 0.05 * yy, 160 + 0 * xx], -1)
    bump = np.exp(-(((xx - w / 2 - k) ** 2 + (yy - h / 2) ** 2) / (2 * (w / 8) ** 2)))
    img += bump[..., None] * np.array([40.0, -20.0, 25.0], np.float32)
    dots = ((xx % 24) - 12) ** 2 + ((yy % 24) - 12) ** 2 < 9
    img[dots] *= 0.3
    img += rng.normal(0, 1.5, img.shape).astype(np.float32)
    return np.clip(img, np.float32(0), np.float32(255)).astype(np.uint8)


def _event_frame(rng: np.random.Generator, h: int, w: int, density: float) -> np.ndarray:
    """Integrated event image: 127 = no event, ±15 per event."""
    img = np.full((h, w), 127, np.uint8)
    hit = rng.random((h, w)) < np.float64(density)
    img[hit] = rng.choice(np.array([97, 112, 142, 157], np.uint8), int(hit.sum()))
    return img


@dataclass
class RigData:
    """Everything one synthetic recording writes, in time order.

    Attributes:
        duration_s: seconds of data.
        plan: (log time ns, stream, index into that stream's payloads), sorted.
        images: per image stream, the frame of each message (pool entries, shared).
        packets: the Evetac events of each 1 ms packet (views into one array).
        event_rate_hz: (mean, quiet, contact) event rates, events/s.
    """

    duration_s: float
    plan: list[tuple[int, str, int]]
    images: dict[str, list[np.ndarray]] = field(default_factory=dict)
    packets: list[np.ndarray] = field(default_factory=list)
    event_rate_hz: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def input_bytes(self) -> dict[str, int]:
        """Bytes handed to the writer per stream (raw pixels, EVENT_DTYPE events, 4-8 floats)."""
        out = {s: sum(f.nbytes for f in frames) for s, frames in self.images.items()}
        out["evetac"] = sum(p.nbytes for p in self.packets)
        for s in ("ee_pose", "action", "gripper"):
            out[s] = 32 * sum(1 for _, name, _ in self.plan if name == s)
        return out


def make_rig_data(
    duration_s: float, *, mean_event_rate: float, seed: int = 0, pool_s: float = 2.0
) -> RigData:
    """Synthetic rig output for ``duration_s`` seconds.

    Image pools hold ``pool_s`` seconds of distinct frames, so no frame repeats inside a
    one-second chunk (repeats would flatter zstd).

    Events: each second is 40 % free space at 2 % of the contact rate and 60 % contact, so the
    mean is ``mean_event_rate``; per packet a Poisson count, uniform pixels and µs times.
    """
    rng = np.random.default_rng(seed)
    pools = {s: max(1, round(pool_s * RATES_HZ[s])) for s in ("wrist", "gelsight", "evetac_frames")}
    h, w = SIZES_HW["wrist"]
    images = {"wrist": [_camera_frame(rng, h, w, k) for k in range(pools["wrist"])]}
    h, w = SIZES_HW["gelsight"]
    images["gelsight"] = [_gel_frame(rng, h, w, k % 50) for k in range(pools["gelsight"])]
    h, w = SIZES_HW["evetac_frames"]
    densities = np.abs(np.sin(np.linspace(0, 6 * np.pi, pools["evetac_frames"]))) * 0.15
    images["evetac_frames"] = [_event_frame(rng, h, w, float(d)) for d in densities]

    plan: list[tuple[int, str, int]] = []
    counts: dict[str, int] = {}
    for j, (s, rate) in enumerate(RATES_HZ.items()):
        n = int(duration_s * rate)
        counts[s] = n
        plan += [(T0_NS + 10_000 * j + round(i * 1e9 / rate), s, i) for i in range(n)]
    plan.sort()
    data = RigData(duration_s, plan)
    for s in ("wrist", "gelsight", "evetac_frames"):
        data.images[s] = [images[s][i % pools[s]] for i in range(counts[s])]

    contact = mean_event_rate / (0.6 + 0.4 * 0.02)
    quiet = 0.02 * contact
    n_packets = counts["evetac"]
    phase = (np.arange(n_packets) % 1000) / 1000.0
    lam = np.where(phase < np.float64(0.4), np.float64(quiet), np.float64(contact)) / 1000.0
    per_packet: np.ndarray = rng.poisson(lam)
    total = int(per_packet.sum())
    events = np.empty(total, EVENT_DTYPE)
    starts = T0_NS + 10_000 * 2 + np.round(np.arange(n_packets) * 1e6).astype(np.int64)
    owner = np.repeat(np.arange(n_packets), per_packet)
    offsets_us = rng.integers(0, 1000, total)
    order = np.lexsort((offsets_us, owner))
    events["t"] = starts[owner] + offsets_us[order] * 1000
    sh, sw = SIZES_HW["evetac"]
    events["x"] = rng.integers(0, sw, total)
    events["y"] = rng.integers(0, sh, total)
    events["p"] = rng.integers(0, 2, total)
    bounds = np.concatenate([[0], np.cumsum(per_packet)])
    data.packets = [events[a:b] for a, b in itertools.pairwise(bounds.tolist())]
    data.event_rate_hz = (total / duration_s, quiet, contact)
    return data
