"""Episode control keys (through a pipe, as the terminal would send them) and the rig's kernels."""

from __future__ import annotations

import itertools
import os
import threading
import time
from pathlib import Path

import numpy as np

from mitas_data.episode import EVENT_DTYPE, EpisodeReader
from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL, EVENT_FRAME_STEP
from mitas_data.functional import clip_delta, crop_resize, frames_skipped
from mitas_data.functional.events import integrate_frames
from mitas_data.rig import load_rig_config, record_rig
from mitas_data.rig.packets import EventPacketizer
from mitas_data.rig.teleop import KeyInput

from .conftest import DRY_RUN


def test_keys_start_discard_mark_success_and_quit(tmp_path: Path) -> None:
    r, w = os.pipe()

    def press() -> None:
        for key, wait in ((" ", 0.3), ("x", 0.8), (" ", 0.3), ("y", 1.2), ("q", 0.3)):
            time.sleep(wait)
            os.write(w, key.encode())

    presser = threading.Thread(target=press)
    with KeyInput(r) as keys:
        presser.start()
        eps = record_rig(load_rig_config(DRY_RUN), tmp_path, episodes=5, keys=keys)
    presser.join()
    os.close(w)
    assert [e.discarded for e in eps] == [True, False]
    assert eps[0].path is None and eps[1].success is True and eps[1].stop_reason == "key"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode_000000.mcap"]
    with EpisodeReader(tmp_path / "episode_000000.mcap") as ep:
        assert ep.success is True
        assert 0.8 < ep.streams["action"].duration_s < 2.0


def test_clip_delta_clips_to_the_paper_limits_and_says_so() -> None:
    d, clipped = clip_delta(np.array([0.1, -0.2, 0.01, 0.3]))
    np.testing.assert_array_equal(d, [0.075, -0.075, 0.01, 0.15])
    assert clipped
    d, clipped = clip_delta(np.array([0.075, 0.0, -0.075, -0.15]))
    assert not clipped and d.tolist() == [0.075, 0.0, -0.075, -0.15]
    d, clipped = clip_delta(np.array([np.nan, 0.0, 0.0, np.inf]))
    assert clipped and d.tolist() == [0.0, 0.0, 0.0, 0.0]


def test_crop_resize_is_the_vendor_border_crop() -> None:
    img = np.arange(2464 * 3280 * 3, dtype=np.uint32).reshape(2464, 3280, 3).astype(np.uint8)
    out = crop_resize(img, crop=0.15, out_wh=(320, 240))
    assert out.shape == (240, 320, 3)
    np.testing.assert_array_equal(crop_resize(img, crop=0.15, out_wh=None), img[370:2094, 492:2788])
    assert frames_skipped(40_000_000, 40_000_000) == 0
    assert frames_skipped(59_000_000, 40_000_000) == 0
    assert frames_skipped(121_000_000, 40_000_000) == 2


def test_packetizer_in_pieces_equals_the_kernel_at_once() -> None:
    rng = np.random.default_rng(0)
    t0 = 1_700_000_000_000_000_000
    n = 5000
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = np.sort(t0 + rng.integers(0, 50_000, n) * 1000)
    ev["x"], ev["y"] = rng.integers(0, 64, n), rng.integers(0, 48, n)
    ev["p"] = rng.integers(0, 2, n)
    pk = EventPacketizer(start_ns=t0, width=64, height=48, downsample=2)
    packets, frames = [], []
    cuts = [t0 + c for c in (0, 1_300_000, 7_000_000, 7_000_001, 22_000_000, 50_000_000)]
    for a, b in itertools.pairwise(cuts):
        part = ev[(ev["t"] >= a) & (ev["t"] < b)]
        p, f = pk.push(part, b - (b - t0) % 1_000_000)
        packets += p
        frames += f
    assert [t for t, _ in packets] == [t0 + k * 1_000_000 for k in range(50)]
    np.testing.assert_array_equal(np.concatenate([e for _, e in packets]), ev)
    assert all(np.all((e["t"] >= t) & (e["t"] < t + 1_000_000)) for t, e in packets)
    ends = np.array([t for t, _ in frames])
    np.testing.assert_array_equal(ends, t0 + 5_000_000 * np.arange(1, 11))
    half = ev.copy()
    half["x"] //= 2
    half["y"] //= 2
    want = integrate_frames(
        half, np.r_[t0, ends], 32, 24, step=EVENT_FRAME_STEP, neutral=EVENT_FRAME_NEUTRAL
    )
    np.testing.assert_array_equal(np.stack([f for _, f in frames]), want)
