"""The issue's "done when": ``mitas record --rig examples/rigs/dry-run.toml --episodes 1
--duration 3 --out DIR`` writes an episode that ``mitas validate`` accepts, and its streams hold
the dry-run sources' content at their rates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mitas_cli.main import main
from mitas_data.episode import EpisodeReader
from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL, EVENT_FRAME_STEP
from mitas_data.functional.events import integrate_frames
from mitas_data.functional.frames import crop_resize

from .conftest import DRY_RUN


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dry")
    args = ["record", "--rig", str(DRY_RUN), "--episodes", "1", "--duration", "3"]
    assert main([*args, "--out", str(out), "--no-keys"]) == 0
    assert main(["validate", str(out)]) == 0
    (path,) = sorted(out.iterdir())
    assert path.name == "episode_000000.mcap"
    return path


def test_metadata_names_the_rig_and_reports_no_drops(episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        assert ep.info.rig == "dry-run" and ep.info.operator == "expert:sim"
        assert ep.info.robot == "sim-4dof" and ep.info.task == "key_insertion"
        outcome = ep.records["mitas.outcome"]
        sensors = ep.sensors
    for s in ("wrist", "gelsight", "evetac", "evetac_frames", "ee_pose", "action", "gripper"):
        assert outcome[f"dropped.{s}"] == "0", s
        assert int(outcome[f"count.{s}"]) > 0
    assert outcome["stop_reason"] == "duration" and outcome["success"] == "unknown"
    assert outcome["clipped.action"] == "0"
    assert (sensors["gelsight"].width, sensors["gelsight"].height) == (160, 120)
    assert sensors["evetac"].rate_hz == 1000.0 and sensors["evetac_frames"].rate_hz == 200.0


def test_rates_match_the_sources(episode: Path) -> None:
    with EpisodeReader(episode) as ep:
        rates = {name: s.rate_hz for name, s in ep.streams.items()}
        span = ep.streams["evetac"].duration_s
    assert 2.9 < span < 3.3
    for name, want in [("wrist", 25), ("gelsight", 25), ("evetac", 1000), ("evetac_frames", 200)]:
        assert abs(rates[name] / want - 1) < 0.05, (name, rates[name])
    for name in ("ee_pose", "action", "gripper"):
        assert abs(rates[name] / 15 - 1) < 0.1, (name, rates[name])


def test_wrist_frames_are_the_video_frames_in_order(
    episode: Path, video_frames: list[np.ndarray]
) -> None:
    with EpisodeReader(episode) as ep:
        frames = ep.read_images("wrist").frames
    assert len(frames) >= 74
    video = np.stack(video_frames).astype(np.int16)
    for k, frame in enumerate(frames):  # JPEG again: small differences; the nearest frame is k
        errs = np.abs(video - frame.astype(np.int16)).mean(axis=(1, 2, 3))
        err = errs[k % len(video)]
        assert err < 1.5 and err <= errs.min() + 0.05, (k, err, int(errs.argmin()))


def test_gelsight_is_the_cropped_images_losslessly_and_the_reference_the_first(
    episode: Path, gelsight_frames: list[np.ndarray]
) -> None:
    with EpisodeReader(episode) as ep:
        frames = ep.read_images("gelsight").frames
        ref = ep.reference("gelsight")
    cropped = [crop_resize(f, crop=0.15, out_wh=(160, 120)) for f in gelsight_frames]
    assert len(frames) >= 74
    for k, frame in enumerate(frames):
        np.testing.assert_array_equal(frame, cropped[k % len(cropped)])
    assert ref is not None
    np.testing.assert_array_equal(ref, cropped[0])


def test_events_are_the_file_events_replayed_in_1ms_packets(
    episode: Path, file_events: dict[str, np.ndarray]
) -> None:
    with EpisodeReader(episode) as ep:
        packet_times = np.array([m.publish_time for m in ep.iter_raw("evetac")], np.int64)
        events = ep.read_events()
        frames = ep.read_images("evetac_frames")
    t0 = int(packet_times[0])
    assert np.all(np.diff(packet_times) == 1_000_000)  # the 1 ms grid, no packet missing
    end = t0 + len(packet_times) * 1_000_000
    # what the file holds for that span, looped at its own length (whole packets)
    ft = (file_events["t"].astype(np.int64) - int(file_events["t"][0])) * 1000  # from the first
    loop_ns = (int(ft[-1]) // 1_000_000 + 1) * 1_000_000
    n_loops = (end - t0) // loop_ns + 1
    want_t = np.concatenate([ft + k * loop_ns for k in range(n_loops)]) + t0
    keep = want_t < end
    assert keep.sum() > 40_000
    np.testing.assert_array_equal(events["t"], want_t[keep])
    for col in ("x", "y", "p"):
        want = np.tile(file_events[col], n_loops)[keep]
        np.testing.assert_array_equal(events[col], want.astype(events[col].dtype))
    # integrated 200 Hz frames: the Evetac kernel over [E - 5 ms, E) of the same events
    ends = frames.times
    assert np.all(np.diff(ends) == 5_000_000) and ends[0] == t0 + 5_000_000
    edges = np.r_[ends[0] - 5_000_000, ends]
    want_frames = integrate_frames(
        events, edges, 160, 120, step=EVENT_FRAME_STEP, neutral=EVENT_FRAME_NEUTRAL
    )
    np.testing.assert_array_equal(frames.frames, want_frames)
    assert (frames.frames != EVENT_FRAME_NEUTRAL).any()
