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
