"""One answer to the same mistake, whatever the command: folders without episodes."""

from __future__ import annotations

from pathlib import Path

import pytest

from mitas_cli.main import main


def _cases(d: Path, tmp: Path) -> list[list[str]]:
    return [
        ["info", str(d)],
        ["validate", str(d)],
        ["windows", str(d)],
        ["train", str(d), "--out", str(tmp / "run")],
        ["export", "lerobot", str(d), "-o", str(tmp / "lerobot")],
        ["viz", str(d), "--save", str(tmp / "out.rrd")],
    ]


@pytest.mark.parametrize("name", ["empty", "dir.mcap"])  # a folder named like a file, too
def test_no_episode_files_is_one_usage_error_everywhere(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / name
    d.mkdir()
    (d / "notes.txt").write_text("not an episode")
    for args in _cases(d, tmp_path):
        code = main(args)
        err = capsys.readouterr().err
        assert code == 2, (args, err)
        assert f"no episode files (*.mcap) under {d}" in err.replace("\n", ""), (args, err)
        assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # nothing written


def test_convert_names_a_missing_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.bag"
    assert main(["convert", str(missing), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err.replace("\n", "") and "no such bag or event file" in err
    assert "no streams mapped" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written


def test_user_facing_names_in_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.episode.conftest import write_synthetic

    ep = write_synthetic(tmp_path / "ep.mcap", duration_s=0.5).path
    notes = tmp_path / "notes.mcap"
    notes.write_text("my notes")
    cases = [
        (["windows", str(ep), "--window-ms", "-5"], "--window-ms"),  # not 'window_ns'
        (["record", "--out", str(notes)], "folder for the episode files"),  # not a .partial
        (["convert", str(ep), "--inspect"], "is a mitas episode already"),  # not 'ros2'
    ]
    for args, needle in cases:
        code = main(args)
        out = capsys.readouterr()
        text = (out.out + out.err).replace("\n", "")
        assert code == 2 or (args[0] == "convert" and code == 1), (args, code, text)
        assert needle in text and "Traceback" not in text, (args, text)
        assert "window_ns" not in text and ".partial" not in text and "ros2" not in text
    assert notes.read_text() == "my notes"
