"""Each of validate's checks, triggered by a crafted bad file."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mitas_data.episode import spec
from mitas_data.episode.validate import Problem, episode_files, validate_episode

from .conftest import Written, rewrite, write_synthetic


def only(problems: list[Problem], needle: str) -> Problem:
    hits = [p for p in problems if needle in p.message]
    assert hits, f"no problem mentions {needle!r}: {[p.render() for p in problems]}"
    return hits[0]


def test_good_file_has_no_problem(good_episode: Written) -> None:
    assert validate_episode(good_episode.path) == []


def test_not_mcap(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello world, not an mcap file at all")
    assert "not an MCAP file" in only(validate_episode(path), "MCAP").message


def test_missing_file(tmp_path: Path) -> None:
    only(validate_episode(tmp_path / "none.mcap"), "no such file")


def test_truncated(tmp_path: Path, good_episode: Written) -> None:
    data = good_episode.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    p = only(validate_episode(cut), "footer")
    assert "mitas recover" in p.message


def test_partial_file_is_reported(tmp_path: Path, good_episode: Written) -> None:
    part = tmp_path / "ep.mcap.partial"
    part.write_bytes(good_episode.path.read_bytes())
    assert episode_files([tmp_path]) == [part]
    only(validate_episode(part), "unfinished")


def test_other_profile(tmp_path: Path, good_episode: Written) -> None:
    bad = rewrite(good_episode.path, tmp_path / "ros.mcap", profile="ros2")
    only(validate_episode(bad), "profile is 'ros2'")


def test_newer_format_version(tmp_path: Path, good_episode: Written) -> None:
    def bump(name: str, data: dict[str, str]) -> dict[str, str]:
        newer = f"{spec.FORMAT_MAJOR + 1}.0"
        return {**data, "format_version": newer} if name == "mitas.episode" else data

    bad = rewrite(good_episode.path, tmp_path / "v2.mcap", metadata=bump)
    only(validate_episode(bad), "newer than this mitas reads")


def test_metadata_incomplete(tmp_path: Path, good_episode: Written) -> None:
    def drop(name: str, data: dict[str, str]) -> dict[str, str]:
        if name == "mitas.episode":
            data.pop("operator")
        return data

    only(
        validate_episode(rewrite(good_episode.path, tmp_path / "m.mcap", metadata=drop)), "operator"
    )

    def no_sensor(name: str, data: dict[str, str]) -> dict[str, str]:
        return {k: v for k, v in data.items() if not k.startswith("gripper.")}

    p = only(
        validate_episode(rewrite(good_episode.path, tmp_path / "s.mcap", metadata=no_sensor)),
        "does not describe",
    )
    assert p.stream == "gripper"


def test_missing_streams(tmp_path: Path) -> None:
    w = write_synthetic(tmp_path / "ep.mcap", streams=("wrist", "ee_pose", "action", "gripper"))
    problems = validate_episode(w.path)
    assert only(problems, "required stream").stream == "gelsight"
    only(problems, "no Evetac stream")


def test_non_monotonic_timestamps(tmp_path: Path, good_episode: Written) -> None:
    t_bad = good_episode.times["gelsight"][10]
    t_prev = good_episode.times["gelsight"][8]

    def back(stream: str, msg):  # type: ignore[no-untyped-def]
        if stream == "gelsight" and msg.log_time == t_bad:
            return dataclasses.replace(msg, log_time=t_prev - 1)
        return msg

    p = only(
        validate_episode(rewrite(good_episode.path, tmp_path / "b.mcap", message=back)), "goes back"
    )
    assert p.stream == "gelsight"
    assert (
        p.time_s is not None
        and abs(p.time_s - (t_prev - 1 - good_episode.times["wrist"][0]) / 1e9) < 1e-6
    )


def test_rate_off(tmp_path: Path) -> None:
    w = write_synthetic(tmp_path / "ep.mcap", rates={"gelsight": 15.0})
    p = only(validate_episode(w.path), "rate")
    assert p.stream == "gelsight" and "15.00 Hz" in p.message


def test_gap(tmp_path: Path) -> None:
    w = write_synthetic(tmp_path / "ep.mcap", duration_s=3.0, skip={"wrist": (1.0, 1.6)})
    p = only(validate_episode(w.path, options=None), "gap of")
    assert p.stream == "wrist"
    assert p.time_s is not None and 0.9 < p.time_s < 1.0


def test_streams_not_overlapping(tmp_path: Path) -> None:
    w = write_synthetic(
        tmp_path / "ep.mcap", duration_s=4.0, spans={"wrist": (3.0, 4.0), "gelsight": (0.0, 1.0)}
    )
    p = only(validate_episode(w.path), "share only")
    assert "wrist starts last" in p.message and "gelsight ends first" in p.message


def test_undecodable_message(tmp_path: Path, good_episode: Written) -> None:
    t_bad = good_episode.times["evetac"][5]

    def corrupt(stream: str, msg):  # type: ignore[no-untyped-def]
        if stream == "evetac" and msg.log_time == t_bad:
            return dataclasses.replace(msg, data=b"\xff\xff\xff garbage")
        return msg

    p = only(
        validate_episode(rewrite(good_episode.path, tmp_path / "c.mcap", message=corrupt)), "decode"
    )
    assert p.stream == "evetac"


def test_frame_size_differs_from_declared(tmp_path: Path, good_episode: Written) -> None:
    def shrink(name: str, data: dict[str, str]) -> dict[str, str]:
        return {**data, "gelsight.width": "41"} if name == "mitas.sensors" else data

    p = only(
        validate_episode(rewrite(good_episode.path, tmp_path / "d.mcap", metadata=shrink)),
        "declared 41x30",
    )
    assert p.stream == "gelsight"


@pytest.mark.parametrize("stream", ["evetac"])
def test_events_outside_sensor(tmp_path: Path, good_episode: Written, stream: str) -> None:
    def narrow(name: str, data: dict[str, str]) -> dict[str, str]:
        return {**data, f"{stream}.width": "2"} if name == "mitas.sensors" else data

    p = only(
        validate_episode(rewrite(good_episode.path, tmp_path / "e.mcap", metadata=narrow)),
        "outside",
    )
    assert p.stream == stream


def test_a_recorder_stall_that_loses_nothing_is_not_a_gap(tmp_path: Path) -> None:
    """Log times stop for 0.5 s (the recorder stalled) and resume with a burst; the publish
    (sensor) times stay regular: nothing is missing, the file is valid."""
    from .conftest import T0

    w = write_synthetic(tmp_path / "ep.mcap", duration_s=3.0)
    burst = iter(range(1, 10**6))

    def stall(stream: str, msg):  # type: ignore[no-untyped-def]
        if stream == "wrist" and T0 + 1_000_000_000 <= msg.log_time < T0 + 1_500_000_000:
            return dataclasses.replace(msg, log_time=T0 + 1_500_000_000 + next(burst))
        return msg

    stalled = rewrite(w.path, tmp_path / "stalled.mcap", message=stall)
    assert validate_episode(stalled) == []
