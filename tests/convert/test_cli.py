"""``mitas convert`` through typer: folders of bags, per-file failures, --inspect."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from mitas_cli.commands import convert
from mitas_data.convert import load_map
from mitas_data.episode import EpisodeReader
from mitas_data.episode.validate import validate_episode

from .bags import TOPICS, Expected

app = typer.Typer()
convert.register(app)
app.command("noop")(lambda: None)  # two commands, so "convert" is a sub-command as in mitas

TOPIC_ARGS = [
    a
    for s in ("wrist", "gelsight", "evetac", "ee_pose")
    for a in ("--topic", f"{s}={TOPICS['wrist_jpeg' if s == 'wrist' else s]}")
]


def test_folder_of_bags_with_one_corrupt(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    src = tmp_path / "bags"
    src.mkdir()
    shutil.copy(bags["ros1"][0], src / "a.bag")
    shutil.copytree(bags["mcap"][0], src / "b")
    data = bags["ros1"][0].read_bytes()
    (src / "c.bag").write_bytes(data[: len(data) // 3])
    out = tmp_path / "episodes"
    res = CliRunner().invoke(app, ["convert", str(src), "-o", str(out), *TOPIC_ARGS])
    assert res.exit_code == 1, res.output
    assert "c.bag" in res.output and "failed" in res.output
    assert "2 of 3 bag(s)" in res.output
    assert sorted(p.name for p in out.iterdir()) == ["a.mcap", "b.mcap"]
    for i, name in enumerate(["a.mcap", "b.mcap"]):
        assert validate_episode(out / name) == []
        with EpisodeReader(out / name) as r:
            assert r.info.episode_index == i
            assert r.streams["wrist"].count == len(bags["ros1"][1].log[TOPICS["wrist_jpeg"]])


def test_inspect_writes_a_usable_map(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(convert.console, "width", 200)  # room for the whole table
    bag, exp = bags["sqlite3"]
    mp = tmp_path / "map.toml"
    res = CliRunner().invoke(app, ["convert", "--inspect", str(bag), "-o", str(mp)])
    assert res.exit_code == 0, res.output
    assert TOPICS["evetac"] in res.output and "dvs_msgs/msg/EventArray" in res.output
    assert str(len(exp.log[TOPICS["evetac"]])) in res.output
    tmap = load_map(mp)
    assert tmap.streams["evetac"].topic == TOPICS["evetac"]
    out = tmp_path / "eps"
    res = CliRunner().invoke(app, ["convert", str(bag), "-o", str(out), "--map", str(mp)])
    assert res.exit_code == 0, res.output
    assert validate_episode(out / "fixture_sqlite3.mcap") == []


def test_no_streams_is_a_usage_error(
    bags: dict[str, tuple[Path, Expected]], tmp_path: Path
) -> None:
    res = CliRunner().invoke(app, ["convert", str(bags["ros1"][0]), "-o", str(tmp_path)])
    assert res.exit_code != 0
    assert "no streams mapped" in str(res.exception)
