"""``mitas convert`` through the real entry point: the issue's acceptance case, folders of
bags with per-file failures, splitting, event-file dispatch, --inspect, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from mitas_cli.commands import convert
from mitas_cli.main import main
from mitas_data.convert import load_map
from mitas_data.episode import EpisodeReader
from mitas_data.episode.validate import validate_episode

from .bags import TOPICS, Expected, write_bag

Bags = dict[str, tuple[Path, Expected]]
ACCEPT = {"wrist": "wrist_jpeg", "gelsight": "gelsight", "evetac": "evetac", "ee_pose": "ee_pose"}
TOPIC_ARGS = [a for s, k in ACCEPT.items() for a in ("--topic", f"{s}={TOPICS[k]}")]


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    code = main(["convert", *args])
    cap = capsys.readouterr()
    return code, cap.out + cap.err


def test_ros1_bag_with_topic_options_alone_is_a_valid_episode_with_the_bags_counts(
    bags: Bags, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Done-when: Image, CompressedImage, EventArray and PoseStamped, --topic options only."""
    bag, exp = bags["ros1"]
    out = tmp_path / "eps"
    code, text = run(capsys, str(bag), "-o", str(out), *TOPIC_ARGS, "--jobs", "1")
    assert code == 0, text
    ep = out / "fixture.mcap"
    assert sorted(p.name for p in out.iterdir()) == ["fixture.mcap"]
    assert validate_episode(ep) == []
    assert main(["validate", str(ep)]) == 0
    with EpisodeReader(ep) as r:
        for stream, key in ACCEPT.items():
            assert r.streams[stream].count == len(exp.log[TOPICS[key]]), stream
            np.testing.assert_array_equal(r.streams[stream].log_times, exp.log[TOPICS[key]])
        n_events = sum(len(d[0]) for d in exp.data[TOPICS["evetac"]])
        assert len(r.read_events()) == n_events > 0
        assert r.info.extra["source_format"] == "rosbag1"


def test_folder_of_bags_with_one_corrupt(
    bags: Bags, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "bags"
    src.mkdir()
    shutil.copy(bags["ros1"][0], src / "a.bag")
    shutil.copytree(bags["mcap"][0], src / "b")
    shutil.copytree(bags["sqlite3"][0], src / "d")
    data = bags["ros1"][0].read_bytes()
    (src / "c.bag").write_bytes(data[: len(data) // 3])
    out = tmp_path / "episodes"
    code, text = run(capsys, str(src), "-o", str(out), *TOPIC_ARGS, "--jobs", "2")
    assert code == 1, text
    assert "failed" in text and "c.bag" in text and "Traceback" not in text
    assert "3 valid episode(s) from 3 of 4 source(s); 1 failed" in text
    assert sorted(p.name for p in out.iterdir()) == ["a.mcap", "b.mcap", "d.mcap"]
    for i, name in zip((0, 1, 3), ["a.mcap", "b.mcap", "d.mcap"], strict=True):
        assert validate_episode(out / name) == []
        with EpisodeReader(out / name) as r:
            assert r.info.episode_index == i  # the source's place in the sorted folder
            assert r.streams["wrist"].count == len(bags["ros1"][1].log[TOPICS["wrist_jpeg"]])


def test_bad_bags_fail_with_topic_and_time_and_leave_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "bad"
    src.mkdir()
    topics = ("wrist_jpeg", "gelsight", "evetac", "ee_pose")
    exp = write_bag(src / "rev.bag", "ros1", topics=topics, reverse_stamp_at=10)
    out = tmp_path / "eps"
    code, text = run(capsys, str(src / "rev.bag"), "-o", str(out), *TOPIC_ARGS)
    assert code == 1 and "Traceback" not in text
    t = exp.log[TOPICS["ee_pose"]][11] / 1e9
    assert f"stream ee_pose (topic {TOPICS['ee_pose']}) at {t:.3f} s" in text
    assert "not after the previous one" in text
    assert not out.exists() or list(out.iterdir()) == []
    # a mapped topic of a type no stream takes, and a topic the bag lacks
    code, text = run(
        capsys, str(src / "rev.bag"), "-o", str(out), *TOPIC_ARGS, "--topic", "gripper=/nope"
    )
    assert code == 1 and "/nope" in text and "is not in the bag" in text
    code, text = run(
        capsys, str(src / "rev.bag"), "-o", str(out), "--topic", f"action={TOPICS['gelsight']}"
    )
    assert code == 1 and "sensor_msgs/msg/Image" in text and TOPICS["gelsight"] in text
    assert not out.exists() or list(out.iterdir()) == []


def test_split_topic_names_episodes(
    rich_bags: Bags, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, _ = rich_bags["ros1"]
    mp = tmp_path / "m.toml"
    mp.write_text(
        f'[streams.wrist]\ntopic = "{TOPICS["wrist"]}"\n'
        f'[streams.gelsight]\ntopic = "{TOPICS["gelsight"]}"\n'
        f'[streams.evetac]\ntopic = "{TOPICS["evt3"]}"\n'
        '[streams.ee_pose]\ntopic = "/tf"\nparent = "panda_link0"\nchild = "panda_hand"\n'
    )
    out = tmp_path / "eps"
    code, text = run(
        capsys, str(bag), "-o", str(out), "--map", str(mp), "--split-topic", TOPICS["marker"]
    )
    assert code == 0, text
    assert sorted(p.name for p in out.iterdir()) == ["rich_000.mcap", "rich_001.mcap"]
    gap = tmp_path / "gap"
    code, text = run(capsys, str(bag), "-o", str(gap), "--map", str(mp), "--split-gap", "5")
    assert code == 0, text
    assert sorted(p.name for p in gap.iterdir()) == ["rich_000.mcap"]


def test_event_files_go_to_the_event_converter(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    n = 2000
    npz = tmp_path / "ev.npz"
    np.savez(
        npz,
        t=np.sort(rng.integers(0, 500_000, n)),
        x=rng.integers(0, 32, n),
        y=rng.integers(0, 24, n),
        p=rng.integers(0, 2, n),
    )
    out = tmp_path / "eps"
    code, text = run(capsys, str(npz), "-o", str(out), "--sensor-size", "40x30")
    assert code == 1  # no wrist, gelsight, poses: converted but not a valid episode
    assert "invalid" in text and "Traceback" not in text
    with EpisodeReader(out / "ev.mcap") as r:
        assert len(r.read_events()) == n
        assert (r.sensors["evetac"].width, r.sensors["evetac"].height) == (40, 30)
    code, text = run(capsys, str(npz), "-o", str(out), "--sensor-size", "40by30")
    assert code == 2 and "WIDTHxHEIGHT" in text


def test_inspect_writes_a_usable_map(
    bags: Bags, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(convert.console, "width", 200)  # room for the whole table
    bag, exp = bags["sqlite3"]
    mp = tmp_path / "map.toml"
    code, text = run(capsys, "--inspect", str(bag), "-o", str(mp))
    assert code == 0, text
    assert TOPICS["evetac"] in text and "dvs_msgs/msg/EventArray" in text
    assert str(len(exp.log[TOPICS["evetac"]])) in text
    tmap = load_map(mp)
    assert tmap.streams["evetac"].topic == TOPICS["evetac"]
    out = tmp_path / "eps"
    code, text = run(capsys, str(bag), "-o", str(out), "--map", str(mp))
    assert code == 0, text
    assert validate_episode(out / "fixture_sqlite3.mcap") == []


def test_usage_errors(bags: Bags, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = run(capsys, str(bags["ros1"][0]), "-o", str(tmp_path))
    assert code == 2 and "no streams mapped" in text
    code, text = run(capsys, str(bags["ros1"][0]), "-o", str(tmp_path), *TOPIC_ARGS, "-j", "0")
    assert code == 2 and "--jobs" in text


def test_inspect_suggests_tf_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "tf.bag"
    write_bag(bag, "ros1", topics=("wrist", "gelsight", "evt3", "tf", "gripper_js"))
    mp = tmp_path / "map.toml"
    code, text = run(capsys, "--inspect", str(bag), "-o", str(mp))
    assert code == 0, text
    tmap = load_map(mp)
    ee = tmap.streams["ee_pose"]
    assert (ee.topic, ee.parent, ee.child) == ("/tf", "panda_link0", "panda_hand")
    assert tmap.streams["evetac"].topic == TOPICS["evt3"]
    assert tmap.streams["gripper"].topic == TOPICS["gripper_js"]
    code, text = run(capsys, str(bag), "-o", str(tmp_path / "eps"), "--map", str(mp))
    assert code == 0, text  # the suggestion converts as it is


def test_out_naming_a_mcap_file_writes_that_file(
    bags: Bags, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``-o ep.mcap`` for one source is that episode file, not a folder named ``ep.mcap``;
    for several sources it is refused before anything is written."""
    bag, exp = bags["ros1"]
    ep = tmp_path / "sub" / "ep.mcap"
    code, text = run(capsys, str(bag), "-o", str(ep), *TOPIC_ARGS, "--jobs", "1")
    assert code == 0, text
    assert ep.is_file() and validate_episode(ep) == []
    with EpisodeReader(ep) as r:
        assert r.streams["wrist"].count == len(exp.log[TOPICS["wrist_jpeg"]])
    code, text = run(capsys, str(bag), "-o", str(ep), *TOPIC_ARGS, "--jobs", "1")
    assert code != 0 and "--overwrite" in text  # an existing file is kept
    two = tmp_path / "two.mcap"
    code, text = run(capsys, str(bag), str(bags["mcap"][0]), "-o", str(two), *TOPIC_ARGS)
    assert code == 2 and "names one episode file, but 2 sources" in text.replace("\n", "")
    assert not two.exists()
    rng = np.random.default_rng(0)
    npz = tmp_path / "ev.npz"
    t = np.sort(rng.integers(0, 500_000, 500))
    np.savez(npz, t=t, x=rng.integers(0, 32, 500), y=rng.integers(0, 24, 500), p=t % 2)
    code, text = run(
        capsys, str(npz), "-o", str(tmp_path / "events.mcap"), "--sensor-size", "40x30"
    )
    assert (tmp_path / "events.mcap").is_file() and not (tmp_path / "ev.mcap").exists(), text
