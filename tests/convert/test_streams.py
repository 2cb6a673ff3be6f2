"""tf / TransformStamped poses, evt3 EventPackets, gripper widths, and episode splitting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1

from mitas_data.convert import ConvertOptions, convert_bag, convert_bag_episodes, load_map
from mitas_data.convert.messages import ActionDeriver, actions_from_poses
from mitas_data.convert.rosbag import typestore
from mitas_data.convert.split import SegmentTracker
from mitas_data.episode import EpisodeReader
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import ConfigError, DataError

from .bags import T0, TOPICS, Expected, write_bag
from .conftest import MARKERS, STORAGES

Bags = dict[str, tuple[Path, Expected]]


def write_map(tmp: Path, **streams: str) -> Path:
    """A map file: ``stream="topic"`` or ``stream='topic"\\nkey = ...'`` (extra lines)."""
    text = '[episode]\ntask = "t"\n'
    for name, body in streams.items():
        text += f'[streams.{name}]\ntopic = "{body}\n'
    path = tmp / "map.toml"
    path.write_text(text)
    return path


def base_streams(ee: str = '/tf"\nparent = "panda_link0"\nchild = "/panda_hand"') -> dict:
    return {
        "wrist": TOPICS["wrist"] + '"',
        "gelsight": TOPICS["gelsight"] + '"',
        "evetac": TOPICS["evt3"] + '"',
        "ee_pose": ee,
    }


@pytest.mark.parametrize("storage", STORAGES)
def test_tf_evt3_and_gripper_round_trip(storage: str, rich_bags: Bags, tmp_path: Path) -> None:
    bag, exp = rich_bags[storage]
    mp = write_map(
        tmp_path,
        **base_streams(),
        gripper=TOPICS["gripper_js"] + '"',
    )
    out = tmp_path / "ep.mcap"
    r = convert_bag(bag, out, load_map(mp))
    assert r.problems == [] and validate_episode(out) == []
    assert r.counts["ee_pose"] == r.bag_counts["ee_pose"] == len(exp.log[TOPICS["tf"]])
    assert r.counts["evetac"] == len(exp.log[TOPICS["evt3"]])
    assert exp.evt3 is not None
    assert r.events == len(exp.evt3[0])
    with EpisodeReader(out) as ep:
        poses = ep.read_poses()
        np.testing.assert_array_equal(poses.times, exp.stamp[TOPICS["tf"]])
        np.testing.assert_allclose(poses.position, [d[0] for d in exp.data[TOPICS["tf"]]])
        np.testing.assert_allclose(poses.yaw, [d[1] for d in exp.data[TOPICS["tf"]]], atol=1e-9)
        ev = ep.read_events()
        for i, name in enumerate("txyp"):
            np.testing.assert_array_equal(ev[name], exp.evt3[i])
        assert (ep.sensors["evetac"].width, ep.sensors["evetac"].height) == (64, 48)
        g = ep.read_gripper()
        np.testing.assert_array_equal(g.times, exp.stamp[TOPICS["gripper_js"]])
        np.testing.assert_allclose(g.width, exp.data[TOPICS["gripper_js"]])
        np.testing.assert_array_equal(g.closed, np.array(exp.data[TOPICS["gripper_js"]]) < 0.04)
        assert np.all(np.isnan(g.force))
        assert len(ep.read_actions().times) > 10  # derived from the tf poses


def test_transform_stamped_and_float_gripper_with_scale(rich_bags: Bags, tmp_path: Path) -> None:
    bag, exp = rich_bags["mcap"]
    mp = write_map(
        tmp_path,
        **base_streams(TOPICS["tf_stamped"] + '"'),
        gripper=TOPICS["gripper_f"] + '"\nscale = 0.001\nclosed_below = 0.05',
    )
    r = convert_bag(bag, tmp_path / "ep.mcap", load_map(mp))
    assert r.problems == []
    with EpisodeReader(r.path) as ep:
        poses = ep.read_poses()
        np.testing.assert_array_equal(poses.times, exp.stamp[TOPICS["tf_stamped"]])
        g = ep.read_gripper()
        want = np.array(exp.data[TOPICS["gripper_f"]])
        np.testing.assert_array_equal(g.times, exp.log[TOPICS["gripper_f"]])  # no header
        np.testing.assert_allclose(g.width, want)
        np.testing.assert_array_equal(g.closed, want < 0.05)


def test_tf_needs_frames_and_names_the_pairs(rich_bags: Bags, tmp_path: Path) -> None:
    bag, _ = rich_bags["ros1"]
    out = tmp_path / "o" / "ep.mcap"
    with pytest.raises(DataError) as info:
        convert_bag(bag, out, load_map(write_map(tmp_path, **base_streams('/tf"'))))
    assert "parent and child" in info.value.message and info.value.stream == "ee_pose"
    with pytest.raises(DataError) as info:
        ee = '/tf"\nparent = "panda_link0"\nchild = "gripper"'
        convert_bag(bag, out, load_map(write_map(tmp_path, **base_streams(ee))))
    assert info.value.hint is not None and "panda_link0 -> panda_hand" in info.value.hint
    assert not out.parent.exists() or list(out.parent.iterdir()) == []


def _packet_bag(path: Path, encoding: str) -> None:
    ts = typestore(ros2=False)
    T = ts.types
    name = "event_camera_msgs/msg/EventPacket"
    with Writer1(path) as w:
        conn = w.add_connection("/ev", name, typestore=ts)
        for i in range(3):
            t = T0 + i * 1_000_000
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            hdr = T["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="")
            msg = T[name](
                header=hdr, height=4, width=4, seq=i, time_base=0, encoding=encoding,
                is_bigendian=False, events=np.zeros(8, np.uint8),
            )  # fmt: skip
            w.write(conn, t, ts.serialize_ros1(msg, name))


def test_mono_event_packets_are_refused_by_topic(tmp_path: Path) -> None:
    bag = tmp_path / "mono.bag"
    _packet_bag(bag, "mono")
    out = tmp_path / "o" / "ep.mcap"
    with pytest.raises(DataError) as info:
        convert_bag(bag, out, load_map(write_map(tmp_path, evetac='/ev"')))
    err = info.value
    assert "/ev" in err.message and "'mono'" in err.message and err.time_ns == T0
    assert list(out.parent.iterdir()) == []


def test_split_by_bool_marker(rich_bags: Bags, tmp_path: Path) -> None:
    bag, exp = rich_bags["sqlite3"]
    opts = ConvertOptions(split_topic=TOPICS["marker"], episode_index=7)
    results = convert_bag_episodes(
        bag, tmp_path / "run3.mcap", load_map(write_map(tmp_path, **base_streams())), options=opts
    )
    assert [r.path.name for r in results] == ["run3_000.mcap", "run3_001.mcap"]
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["run3_000.mcap", "run3_001.mcap"]
    windows = [(MARKERS[0][0], MARKERS[1][0]), (MARKERS[2][0], 99.0)]
    for k, (r, (a, b)) in enumerate(zip(results, windows, strict=True)):
        assert r.problems == [] and r.segment == k
        lo, hi = T0 + int(a * 1e9), T0 + int(b * 1e9)
        for stream, key in (("wrist", "wrist"), ("ee_pose", "tf"), ("evetac", "evt3")):
            inside = [t for t in exp.log[TOPICS[key]] if lo < t < hi]
            assert r.counts[stream] == r.bag_counts[stream] == len(inside), (k, stream)
            with EpisodeReader(r.path) as ep:
                np.testing.assert_array_equal(ep.streams[stream].log_times, inside)
                assert ep.info.episode_index == 7 + k
                assert ep.info.extra["source_segment"] == str(k)
    assert results[0].source_events == sum(r.events for r in results)


def test_split_by_empty_marker_and_by_gap(tmp_path: Path) -> None:
    bag = tmp_path / "gap.bag"
    topics = ("wrist", "gelsight", "evetac", "ee_pose")
    exp = write_bag(
        bag, "ros1", topics=topics, duration_s=2.0, gap=(0.8, 1.2), markers=((0.2, None),)
    )
    tmap = load_map(
        write_map(tmp_path, **{s: TOPICS[s] + '"' for s in topics})
    )  # dvs EventArray here
    by_gap = convert_bag_episodes(
        bag, tmp_path / "g" / "b.mcap", tmap, options=ConvertOptions(split_gap_s=0.2)
    )
    assert [r.path.name for r in by_gap] == ["b_000.mcap", "b_001.mcap"]
    cut = T0 + int(1.0 * 1e9)
    for r, keep in zip(by_gap, (lambda t: t < cut, lambda t: t > cut), strict=True):
        want = [t for t in exp.log[TOPICS["wrist"]] if keep(t)]
        assert r.counts["wrist"] == len(want) and r.problems == []
    # a gap longer than any pause: one episode, still named _000
    one = convert_bag_episodes(
        bag, tmp_path / "h" / "b.mcap", tmap, options=ConvertOptions(split_gap_s=1.0)
    )
    assert [r.path.name for r in one] == ["b_000.mcap"]
    # the Empty marker at 0.2 s starts the only episode; what came before is dropped
    marked = convert_bag_episodes(
        bag, tmp_path / "m" / "b.mcap", tmap,
        options=ConvertOptions(split_topic=TOPICS["marker_empty"]),
    )  # fmt: skip
    start = exp.log[TOPICS["marker_empty"]][0]
    assert len(marked) == 1
    assert marked[0].counts["ee_pose"] == sum(t > start for t in exp.log[TOPICS["ee_pose"]])
    with pytest.raises(DataError, match="split topic"):
        convert_bag_episodes(
            bag, tmp_path / "x.mcap", tmap, options=ConvertOptions(split_topic=TOPICS["wrist"])
        )
    with pytest.raises(ConfigError):
        SegmentTracker(gap_ns=0)


def test_segment_tracker() -> None:
    tr = SegmentTracker(by_marker=True, gap_ns=10)
    assert tr.message(0) is None
    tr.marker(True)
    assert [tr.message(t) for t in (1, 5, 15, 26)] == [0, 0, 0, 1]
    tr.marker(False)
    assert tr.message(27) is None
    tr.marker(True)
    assert tr.message(100) == 2  # a gap while closed opens nothing; the marker opened #2


def test_streaming_actions_equal_the_batch_kernel() -> None:
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.integers(5_000_000, 40_000_000, 200)).astype(np.int64)
    pos = np.cumsum(rng.normal(0, 0.01, (200, 3)), axis=0)
    yaw = np.cumsum(rng.normal(0, 0.6, 200))
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi  # wrapped, as quaternions give it
    ticks, acts = actions_from_poses(t, pos, yaw, rate_hz=15.0)
    d = ActionDeriver(rate_hz=15.0)
    got = [a for i in range(200) for a in d.feed(int(t[i]), pos[i], float(yaw[i]))]
    np.testing.assert_array_equal([g[0] for g in got], ticks)
    np.testing.assert_allclose(np.stack([g[1] for g in got]), acts, atol=1e-12)
    with pytest.raises(DataError):
        d.feed(int(t[-1]), pos[-1], 0.0)
