"""Round trips of fixture bags (ROS 1, ROS 2 sqlite3 and mcap) through ``convert_bag``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mitas_data.convert import ConvertOptions, convert_bag, inspect, load_map, parse_pairs
from mitas_data.episode import EpisodeReader
from mitas_data.episode.validate import validate_episode

from .bags import STAMP_LAG, TOPICS, Expected
from .conftest import STORAGES

FULL = ("wrist", "gelsight", "evetac", "evetac_frames", "ee_pose")


def pairs(*streams: str, wrist: str = "wrist") -> list[str]:
    keys = {s: (wrist if s == "wrist" else s) for s in streams}
    return [f"{s}={TOPICS[k]}" for s, k in keys.items()]


def concat_events(exp: Expected) -> tuple[np.ndarray, ...]:
    parts = exp.data[TOPICS["evetac"]]
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))


@pytest.mark.parametrize("storage", STORAGES)
def test_round_trip_counts_times_content(
    storage: str, bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    bag, exp = bags[storage]
    out = tmp_path / "ep.mcap"
    result = convert_bag(bag, out, parse_pairs(pairs(*FULL)))
    assert result.problems == []
    assert validate_episode(out) == []
    for stream in FULL:
        assert result.counts[stream] == len(exp.log[TOPICS[stream]]) == result.bag_counts[stream]
    t, x, y, p = concat_events(exp)
    assert result.events == len(t)
    with EpisodeReader(out) as r:
        for stream in FULL:
            topic = TOPICS[stream]
            np.testing.assert_array_equal(r.streams[stream].log_times, exp.log[topic])
            assert np.all(np.array(exp.stamp[topic]) == np.array(exp.log[topic]) - STAMP_LAG)
        # publish times are the header stamps, log times the bag times
        for stream in ("wrist", "gelsight", "evetac_frames"):
            series = r.read_images(stream)
            np.testing.assert_array_equal(series.times, exp.stamp[TOPICS[stream]])
            want = np.stack(exp.data[TOPICS[stream]])
            if stream == "wrist":  # JPEG
                assert np.abs(series.frames.astype(int) - want).mean() < 3.0
            else:  # lossless, and gelsight's bgr8 arrives as RGB
                np.testing.assert_array_equal(series.frames, want)
        ev = r.read_events()
        np.testing.assert_array_equal(ev["t"], t)
        np.testing.assert_array_equal(ev["x"], x)
        np.testing.assert_array_equal(ev["y"], y)
        np.testing.assert_array_equal(ev["p"], p)
        assert (r.sensors["evetac"].width, r.sensors["evetac"].height) == (64, 48)
        poses = r.read_poses()
        np.testing.assert_array_equal(poses.times, exp.stamp[TOPICS["ee_pose"]])
        np.testing.assert_allclose(poses.position, [d[0] for d in exp.data[TOPICS["ee_pose"]]])
        np.testing.assert_allclose(
            poses.yaw, [d[1] for d in exp.data[TOPICS["ee_pose"]]], atol=1e-9
        )


def test_ros1_bag_with_topic_options_alone(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    """The issue's acceptance case: Image, CompressedImage, EventArray, PoseStamped."""
    bag, exp = bags["ros1"]
    out = tmp_path / "ep.mcap"
    streams = ("wrist", "gelsight", "evetac", "ee_pose")
    result = convert_bag(bag, out, parse_pairs(pairs(*streams, wrist="wrist_jpeg")))
    assert result.problems == []
    assert result.counts["wrist"] == len(exp.log[TOPICS["wrist_jpeg"]])
    assert result.events == len(concat_events(exp)[0])
    with EpisodeReader(out) as r:
        frames = r.read_images("wrist").frames.astype(int)
        want = np.stack(exp.data[TOPICS["wrist_jpeg"]])
        assert np.abs(frames - want).mean() < 3.0  # decoded (BGR) and re-encoded as RGB JPEG
        assert r.info.extra["source_format"] == "rosbag1"


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_derived_actions_follow_the_pose_trajectory(
    storage: str, bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    bag, exp = bags[storage]
    out = tmp_path / "ep.mcap"
    result = convert_bag(
        bag, out, parse_pairs(pairs(*FULL)), options=ConvertOptions(control_rate_hz=10.0)
    )
    assert result.problems == []
    with EpisodeReader(out) as r:
        acts = r.read_actions()
        assert float(r.info.control_rate_hz) == 10.0
    stamps = np.array(exp.stamp[TOPICS["ee_pose"]])
    np.testing.assert_array_equal(np.diff(acts.times), 100_000_000)
    assert acts.times[0] == stamps[0]
    assert len(acts.times) == (stamps[-1] - stamps[0]) // 100_000_000
    # the fixture moves +x at 0.01 m/s, -z at 0.02 m/s and turns at 0.3 rad/s (in base frame)
    yaw = 0.3 * (acts.times - stamps[0]) / 1e9
    dt = 0.1
    np.testing.assert_allclose(acts.delta[:, 0], np.cos(yaw) * 0.01 * dt, atol=1e-9)
    np.testing.assert_allclose(acts.delta[:, 1], -np.sin(yaw) * 0.01 * dt, atol=1e-9)
    np.testing.assert_allclose(acts.delta[:, 2], -0.02 * dt, atol=1e-9)
    np.testing.assert_allclose(acts.delta[:, 3], 0.3 * dt, atol=1e-9)


def test_action_topic_is_kept(bags: dict[str, tuple[Path, Expected]], tmp_path: Path) -> None:
    bag, exp = bags["sqlite3"]
    out = tmp_path / "ep.mcap"
    result = convert_bag(bag, out, parse_pairs(pairs(*FULL, "action")))
    assert result.problems == []
    with EpisodeReader(out) as r:
        acts = r.read_actions()
    np.testing.assert_array_equal(acts.times, exp.stamp[TOPICS["action"]])
    np.testing.assert_allclose(acts.delta, np.stack(exp.data[TOPICS["action"]]))


def test_map_file_resize_colour_and_episode_fields(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    bag, exp = bags["mcap"]
    mp = tmp_path / "map.toml"
    mp.write_text(
        '[episode]\ntask = "wiping"\nrobot = "franka-fr3"\n\n'
        f'[streams.wrist]\ntopic = "{TOPICS["wrist"]}"\nresize = [32, 24]\nmodel = "D435"\n'
        f'[streams.gelsight]\ntopic = "{TOPICS["gelsight"]}"\ncolour = "rgb"\n'
        f'[streams.evetac_frames]\ntopic = "{TOPICS["evetac_frames"]}"\nresize = [16, 12]\n'
        f'[streams.ee_pose]\ntopic = "{TOPICS["ee_pose"]}"\n'
    )
    out = tmp_path / "ep.mcap"
    result = convert_bag(bag, out, load_map(mp))
    assert result.problems == []
    with EpisodeReader(out) as r:
        assert r.info.task == "wiping" and r.info.robot == "franka-fr3"
        assert r.sensors["wrist"].model == "D435"
        assert r.read_images("wrist").frames.shape[1:] == (24, 32, 3)
        # colour = "rgb" overrides the bgr8 label: channels arrive unswapped
        want = np.stack(exp.data[TOPICS["gelsight"]])[..., ::-1]
        np.testing.assert_array_equal(r.read_images("gelsight").frames, want)
        ef = r.read_images("evetac_frames").frames
        assert ef.shape[1:] == (12, 16)
        assert set(np.unique(ef)) <= {112, 127, 142}  # nearest neighbour keeps event levels


def test_missing_required_streams_are_reported(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    bag, _ = bags["ros1"]
    out = tmp_path / "ep.mcap"
    result = convert_bag(bag, out, parse_pairs(pairs("wrist", "ee_pose")))
    assert out.exists()
    text = "\n".join(result.problems)
    assert "gelsight" in text and "Evetac" in text


def test_inspect_lists_topics_and_suggests_a_map(
    bags: dict[str, tuple[Path, Expected]],
) -> None:
    bag, exp = bags["mcap"]
    topics, suggestion = inspect(bag)
    by_topic = {t.topic: t for t in topics}
    assert set(by_topic) == set(exp.log)
    for topic, logs in exp.log.items():
        assert by_topic[topic].count == len(logs)
        assert by_topic[topic].rate_hz == pytest.approx(
            (len(logs) - 1) / ((logs[-1] - logs[0]) / 1e9)
        )
    assert by_topic[TOPICS["evetac"]].msgtype == "dvs_msgs/msg/EventArray"
    assert suggestion["evetac"] == TOPICS["evetac"]
    assert suggestion["evetac_frames"] == TOPICS["evetac_frames"]
    assert suggestion["gelsight"] == TOPICS["gelsight"]
    assert suggestion["ee_pose"] == TOPICS["ee_pose"]
    assert suggestion["wrist"] in (TOPICS["wrist"], TOPICS["wrist_jpeg"])
