"""One exit-code scheme and one answer to the same mistake, whatever the command (README:
0 done, 1 invalid or unreadable data, 2 a usage mistake, 130 interrupted)."""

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
        (["record", "--out", str(tmp_path / "demos"), "--late-press"], "--late-steps"),
    ]
    for args, needle in cases:
        code = main(args)
        out = capsys.readouterr()
        text = (out.out + out.err).replace("\n", "")
        assert code == 2 or (args[0] == "convert" and code == 1), (args, code, text)
        assert needle in text and "Traceback" not in text, (args, text)
        assert "window_ns" not in text and ".partial" not in text and "ros2" not in text
        assert "late_steps" not in text
    assert notes.read_text() == "my notes"
    assert not (tmp_path / "demos").exists()


def _table(x: Path, ep: Path, bad: Path) -> list[tuple[list[str], int, str]]:
    """(arguments, exit code, text the message must hold): every command, each kind of
    mistake it can meet. ``x`` holds: ``nope*`` (missing), ``bad/bad.mcap`` (not an episode),
    ``run/`` (a folder that is not a run), ``taken.rrd`` and ``taken/`` (existing outputs)."""
    nope, run = str(x / "nope"), str(x / "run")
    return [
        # a missing input: 2, "no such ..."
        (["info", nope], 2, "no such episode file or folder"),
        (["validate", nope], 2, "no such episode file or folder"),
        (["recover", nope], 2, "no such episode file"),
        (["windows", nope], 2, "no such episode file or folder"),
        (["train", nope, "--out", str(x / "t")], 2, "no such episode file or folder"),
        (["viz", nope, "--save", str(x / "v.rrd")], 2, "no such episode file or folder"),
        (["export", "lerobot", nope, "-o", str(x / "lr")], 2, "no such episode file or folder"),
        (["convert", nope, "-o", str(x / "c")], 2, "no such bag or event file"),
        (["record", "--rig", nope, "--out", str(x / "r")], 2, "no such rig config file"),
        (["eval", nope, "--sim"], 2, "no such run or checkpoint folder"),
        (["probe", nope, "--data", str(ep)], 2, "no such run or checkpoint folder"),
        (["attention-report", nope, str(ep), "--out", str(x / "a")], 2, "no such run"),
        # a bad option value: 2
        (["demo", "--episodes", "0"], 2, "--episodes"),
        (["record", "--episodes", "0", "--out", str(x / "r")], 2, "--episodes"),
        (["record", "--kick-rate", "2", "--out", str(x / "r")], 2, "--kick-rate"),
        (["record", "--aim-mm", "-1", "--out", str(x / "r")], 2, "--aim-mm"),
        (["record", "--late-steps", "-1", "--out", str(x / "r")], 2, "--late-steps"),
        (["record", "--policy", run, "--late-steps", "4", "--out", str(x / "r")], 2, "perturb"),
        (["record", "--policy", nope, "--out", str(x / "r")], 2, "no such run"),
        (["record", "--expert-mix", "0.5", "--out", str(x / "r")], 2, "apply to --policy"),
        (["record", "--policy", run, "--noise-mm", "1", "--out", str(x / "r")], 2, "perturb"),
        (["windows", str(ep), "--window-ms", "-5"], 2, "--window-ms"),
        (["train", str(ep), "--steps", "0", "--out", str(x / "t")], 2, "steps"),
        (["eval", run], 2, "--data"),
        # an existing output without --overwrite: 2, and it is kept
        (["viz", str(ep), "--save", str(x / "taken.rrd")], 2, "--overwrite"),
        (["recover", str(ep), "-o", str(x / "taken.rrd")], 2, "--overwrite"),
        (["export", "lerobot", str(ep), "-o", str(x / "taken")], 2, "--overwrite"),
        # invalid data: 1, naming the file
        (["info", str(bad)], 1, str(bad)),
        (["validate", str(bad)], 1, str(bad)),
        (["recover", str(bad)], 1, str(bad)),
        (["windows", str(bad.parent)], 1, str(bad)),
        (["train", str(bad.parent), "--out", str(x / "t")], 1, str(bad)),
        (["viz", str(bad), "--save", str(x / "v.rrd")], 1, str(bad)),
        (["export", "lerobot", str(bad.parent), "-o", str(x / "lr")], 1, str(bad)),
        (["eval", run, "--sim"], 1, "not a mitas checkpoint"),
        (["probe", run, "--data", str(ep)], 1, "not a mitas checkpoint"),
        (["attention-report", run, str(ep), "--out", str(x / "a")], 1, "not a mitas checkpoint"),
    ]


def test_exit_codes_over_every_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Table-driven: each command meets a missing input, a bad option, an existing output and
    invalid data, and answers with the README's exit code, one message, no traceback, and
    nothing new on disk."""
    from tests.episode.conftest import write_synthetic

    ep = write_synthetic(tmp_path / "ep.mcap", duration_s=0.5).path
    bad = tmp_path / "bad" / "bad.mcap"
    bad.parent.mkdir()
    bad.write_bytes(b"\x89MCAP0\r\n" + b"not an episode" * 8)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text("{}")
    (tmp_path / "taken.rrd").write_bytes(b"keep me")
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "keep.txt").write_text("keep me")
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    table = _table(tmp_path, ep, bad)
    commands = {args[0] for args, _, _ in table}
    import typer

    from mitas_cli.main import app

    registered = {c.name for c in typer.main.get_command(app).commands.values()}  # type: ignore[attr-defined]
    assert registered - commands == set(), "a command without a row"
    for args, want, needle in table:
        code = main(args)
        out = capsys.readouterr()
        text = (out.out + out.err).replace("\n", "")
        assert code == want, (args, code, text)
        assert needle in " ".join(text.split()) and "Traceback" not in text, (args, text)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert (tmp_path / "taken.rrd").read_bytes() == b"keep me"


def test_a_full_disk_is_one_message_naming_the_path_and_the_cache(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The disk fills while the window cache is built (injected at the OS call): one error line
    naming the folder and the OS's reason, a hint naming the cache and how to move it, exit 1,
    no traceback, and no half-built entry left in the cache."""
    import errno
    import os

    from tests.episode.conftest import write_synthetic

    ep = write_synthetic(tmp_path / "ep.mcap", duration_s=0.5).path
    cache = tmp_path / "cache"
    mkdir = Path.mkdir

    def full(self: Path, *args: object, **kw: object) -> None:
        if self.name.startswith(".tmp-"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        mkdir(self, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "mkdir", full)
    monkeypatch.setenv("MITAS_CACHE_DIR", str(cache))
    code = main(["windows", str(ep)])
    err = capsys.readouterr().err.replace("\n", " ")
    assert code == 1, err
    assert f"error: {cache}/.tmp-" in err and "No space left on device" in err, err
    assert f"hint: free disk space; the window cache ({cache})" in err and "MITAS_CACHE_DIR" in err
    assert "Traceback" not in err
    assert list(cache.iterdir()) == []
