"""Drops are counted, never silent: a slowed writer overflows the bounded queues, and a reader
that falls behind a paced camera loses frames on the sensor side."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mitas_data.episode import EpisodeReader
from mitas_data.rig import HostClock, load_rig_config, record_rig
from mitas_data.rig.config import SourceConfig, Table
from mitas_data.rig.sources import VideoFileCamera

from .conftest import MEDIA, dry_run_variant


def test_slow_writer_drops_are_counted_per_stream_and_in_the_metadata(tmp_path: Path) -> None:
    rig = dry_run_variant(tmp_path, {"queue_s = 2.0": "queue_s = 0.1"})
    (ep,) = record_rig(load_rig_config(rig), tmp_path / "out", duration_s=2.0, write_delay_s=0.002)
    assert ep.path is not None
    with EpisodeReader(ep.path) as r:
        outcome = r.records["mitas.outcome"]
        counts = {name: s.count for name, s in r.streams.items()}
        stamps = np.array([m.publish_time for m in r.iter_raw("evetac")], np.int64)
    # the writer manages ~500 messages/s; the rig makes ~1,300/s: the queues overflow
    ev = ep.streams["evetac"]
    assert ev.dropped_queue > 300
    for name, st in ep.streams.items():
        assert st.written == counts.get(name, 0), name
        assert st.produced == st.written + st.dropped_queue, name
        assert outcome[f"dropped_queue.{name}"] == str(st.dropped_queue)
        assert outcome[f"dropped.{name}"] == str(st.dropped)
    # the missing packets are exactly holes in the 1 ms grid of the written ones
    holes = int((np.diff(stamps) // 1_000_000 - 1).sum())
    assert 0 < holes <= ev.dropped_queue
    assert ep.queue_peak["evetac"] == 1.0


def test_a_reader_late_beyond_the_buffer_loses_frames_counted_as_sensor_drops(
    video_frames: list[np.ndarray],
) -> None:
    table = Table(
        {"path": str(MEDIA / "wrist.avi"), "buffer_frames": 0},
        section="sources.wrist",
        path=None,
    )
    cam = VideoFileCamera(SourceConfig("wrist", "video", table), base=MEDIA)
    cam.open(HostClock())
    try:
        (first,) = cam.read()
        time.sleep(0.23)  # frame 1 was due 40 ms after frame 0: ~4.75 periods late
        (late,) = cam.read()
    finally:
        cam.close()
    lost = cam.sensor_drops()["wrist"]
    assert lost >= 4
    assert late.publish_ns - first.publish_ns == (lost + 1) * 40_000_000
    np.testing.assert_array_equal(first.payload, video_frames[0])
    np.testing.assert_array_equal(late.payload, video_frames[lost + 1])
