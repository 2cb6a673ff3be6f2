"""Bad bags and maps: a MitasError naming topic and time, and nothing left at the output."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import get_types_from_msg

from mitas_data.convert import ConvertOptions, convert_bag, load_map, parse_pairs
from mitas_data.convert.events import parse_event_array_cdr, parse_event_array_ros1
from mitas_data.convert.rosbag import typestore
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import ConfigError, DataError, EpisodeWriteError

from .bags import TOPICS, Expected, write_bag

STREAMS = ("wrist", "gelsight", "evetac", "ee_pose")


def _pairs() -> list[str]:
    return [f"{s}={TOPICS[s]}" for s in STREAMS]


def _nothing_left(out: Path) -> None:
    assert list(out.parent.iterdir()) == [], "partial output left behind"


def test_mapped_topic_absent(bags: dict[str, tuple[Path, Expected]], tmp_path: Path) -> None:
    bag, _ = bags["ros1"]
    out = tmp_path / "out" / "ep.mcap"
    out.parent.mkdir()
    with pytest.raises(DataError) as info:
        convert_bag(bag, out, parse_pairs([*_pairs(), "gripper=/no/such/topic"]))
    assert "/no/such/topic" in info.value.message and info.value.stream == "gripper"
    assert info.value.hint is not None and TOPICS["wrist"] in info.value.hint
    _nothing_left(out)


def test_wrong_message_type_for_stream(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    bag, _ = bags["sqlite3"]
    out = tmp_path / "out" / "ep.mcap"
    out.parent.mkdir()
    bad = [f"wrist={TOPICS['wrist']}", f"ee_pose={TOPICS['gelsight']}"]
    with pytest.raises(DataError) as info:
        convert_bag(bag, out, parse_pairs(bad))
    assert info.value.stream == "ee_pose"
    assert (
        TOPICS["gelsight"] in info.value.message and "sensor_msgs/msg/Image" in info.value.message
    )
    _nothing_left(out)


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_non_monotonic_stamps_name_topic_and_time(storage: str, tmp_path: Path) -> None:
    bag = tmp_path / ("rev.bag" if storage == "ros1" else "rev")
    exp = write_bag(
        bag, storage, topics=("wrist", "gelsight", "evetac", "ee_pose"), reverse_stamp_at=10
    )
    out = tmp_path / "out" / "ep.mcap"
    out.parent.mkdir()
    with pytest.raises(DataError) as info:
        convert_bag(bag, out, parse_pairs(_pairs()))
    err = info.value
    assert err.stream == "ee_pose" and TOPICS["ee_pose"] in err.message
    assert err.time_ns == exp.log[TOPICS["ee_pose"]][11]  # the message whose stamp goes back
    _nothing_left(out)


def test_truncated_ros1_bag(bags: dict[str, tuple[Path, Expected]], tmp_path: Path) -> None:
    src, _ = bags["ros1"]
    bag = tmp_path / "cut.bag"
    data = src.read_bytes()
    bag.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out" / "ep.mcap"
    out.parent.mkdir()
    with pytest.raises(DataError) as info:
        convert_bag(bag, out, parse_pairs(_pairs()))
    assert info.value.path == bag
    _nothing_left(out)


def test_garbage_file_and_missing_bag(tmp_path: Path) -> None:
    bag = tmp_path / "junk.bag"
    bag.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(DataError):
        convert_bag(bag, tmp_path / "a.mcap", parse_pairs(_pairs()))
    with pytest.raises(DataError):
        convert_bag(tmp_path / "absent.bag", tmp_path / "b.mcap", parse_pairs(_pairs()))
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "b.mcap").exists()


def test_bad_pairs_and_map_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        parse_pairs(["wrist"])
    with pytest.raises(ConfigError) as info:
        parse_pairs(["camera=/x"])
    assert "camera" in info.value.message
    with pytest.raises(ConfigError):
        parse_pairs(["wrist=/a", "wrist=/b"])
    mp = tmp_path / "m.toml"
    mp.write_text('[streams.wrist]\ntopic = "/a"\nresize = [0, 3]\n')
    with pytest.raises(ConfigError) as info:
        load_map(mp)
    assert info.value.field == "streams.wrist.resize"
    mp.write_text('[streams.wrist]\ntopic = "/a"\nbrightness = 3\n')
    with pytest.raises(ConfigError):
        load_map(mp)
    mp.write_text("not = [toml")
    with pytest.raises(ConfigError):
        load_map(mp)


@pytest.mark.parametrize("ros2", [False, True])
def test_event_array_fast_path_matches_rosbags(ros2: bool) -> None:
    """The numpy parsers agree with rosbags' own deserialiser, for 0..9 events and any frame_id."""
    rng = np.random.default_rng(1)
    ts = typestore(ros2=ros2)
    T = ts.types
    name = "dvs_msgs/msg/EventArray"
    for n in range(10):
        for frame_id in ("", "a", "ab", "abc", "dvs_frame"):
            stamp = T["builtin_interfaces/msg/Time"](sec=int(rng.integers(0, 2**31)), nanosec=7)
            kw = {"stamp": stamp, "frame_id": frame_id} | ({} if ros2 else {"seq": 5})
            evs = [
                T["dvs_msgs/msg/Event"](
                    x=int(rng.integers(0, 65535)),
                    y=int(rng.integers(0, 65535)),
                    polarity=bool(rng.integers(0, 2)),
                    ts=T["builtin_interfaces/msg/Time"](
                        sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9))
                    ),
                )
                for _ in range(n)
            ]
            msg = T[name](header=T["std_msgs/msg/Header"](**kw), height=480, width=640, events=evs)
            raw = bytes(ts.serialize_cdr(msg, name) if ros2 else ts.serialize_ros1(msg, name))
            pk = (parse_event_array_cdr if ros2 else parse_event_array_ros1)(raw)
            back: Any = ts.deserialize_cdr(raw, name) if ros2 else ts.deserialize_ros1(raw, name)
            assert pk.stamp_ns == back.header.stamp.sec * 10**9 + back.header.stamp.nanosec
            assert (pk.width, pk.height) == (640, 480)
            assert pk.events["x"].tolist() == [e.x for e in back.events]
            assert pk.events["y"].tolist() == [e.y for e in back.events]
            assert pk.events["p"].tolist() == [int(e.polarity) for e in back.events]
            assert pk.events["t"].tolist() == [e.ts.sec * 10**9 + e.ts.nanosec for e in back.events]
            with pytest.raises(DataError):
                (parse_event_array_cdr if ros2 else parse_event_array_ros1)(
                    raw[: len(raw) - 3 if n else 20]
                )


@pytest.mark.parametrize("storage", ["ros1", "sqlite3", "mcap"])
def test_unknown_message_type_names_topic_and_type(storage: str, tmp_path: Path) -> None:
    """A lab's own message type (its definition only in the bag) mapped onto a stream."""
    ts = typestore(ros2=storage != "ros1")
    name = "lab_msgs/msg/Grip"
    ts.register(get_types_from_msg("std_msgs/Header header\nfloat64 grip\n", name))
    T = ts.types
    bag = tmp_path / ("u.bag" if storage == "ros1" else f"u_{storage}")
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    writer: Any = (
        Writer1(bag) if storage == "ros1" else Writer2(bag, version=9, storage_plugin=plugin)
    )
    with writer:
        conn = writer.add_connection("/grip", name, typestore=ts)
        for i in range(3):
            kw = {"seq": 0} if storage == "ros1" else {}
            stamp = T["builtin_interfaces/msg/Time"](sec=1, nanosec=i)
            msg = T[name](header=T["std_msgs/msg/Header"](**kw, stamp=stamp, frame_id=""), grip=0.1)
            ser = ts.serialize_ros1 if storage == "ros1" else ts.serialize_cdr
            writer.write(conn, 10 + i, ser(msg, name))
    out = tmp_path / "out" / "ep.mcap"
    out.parent.mkdir()
    with pytest.raises(DataError) as info:
        convert_bag(bag, out, parse_pairs(["gripper=/grip"]))
    assert "/grip" in info.value.message and name in info.value.message
    assert info.value.stream == "gripper"
    _nothing_left(out)


def test_existing_output_is_kept_unless_overwrite(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    bag, _ = bags["ros1"]
    out = tmp_path / "ep.mcap"
    convert_bag(bag, out, parse_pairs(_pairs()))
    before = out.read_bytes()
    with pytest.raises(EpisodeWriteError) as info:
        convert_bag(bag, out, parse_pairs(_pairs()))
    assert info.value.path == out and "exists" in info.value.message
    assert out.read_bytes() == before
    convert_bag(bag, out, parse_pairs(_pairs()), options=ConvertOptions(overwrite=True))
    assert validate_episode(out) == []
