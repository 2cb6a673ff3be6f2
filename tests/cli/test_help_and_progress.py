"""Help reads like the tools people know; progress shows off a terminal; --quiet, --version."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from mitas_cli._console import LogProgress
from mitas_cli.main import app, main
from mitas_data import __version__

ROOT = Path(__file__).resolve().parents[2]


def _command_paths() -> list[str]:
    """Every command, groups' subcommands included (``export``, ``export lerobot``)."""
    import typer

    out: list[str] = []

    def walk(cmd: object, prefix: str) -> None:
        for name, sub in getattr(cmd, "commands", {}).items():
            out.append(f"{prefix}{name}")
            walk(sub, f"{prefix}{name} ")

    walk(typer.main.get_command(app), "")
    return sorted(out)


COMMANDS = _command_paths()
PYTHON_TYPES = re.compile(r"<(bool|int|float|str|text|path|list\[|int range|float range)", re.I)


def test_every_command_is_listed() -> None:
    want = {"record", "convert", "train", "eval", "viz", "attention-report", "probe"}
    assert want | {"export", "export lerobot"} <= set(COMMANDS)


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_help_has_metavars_not_python_types(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*command.split(), "--help"]) == 0
    text = capsys.readouterr().out
    assert "Usage: mitas" in text
    assert not PYTHON_TYPES.search(text), PYTHON_TYPES.search(text)
    assert "[x>=" not in text and "x>=1" not in text
    usage = next(line for line in text.splitlines() if "Usage:" in line)
    assert "{" not in usage, usage  # arguments as PATH..., not {paths}...
    assert "see the list above" not in text
    assert not re.search(r"\d\.\d{7,}", text), re.search(r"\d\.\d{7,}", text)  # rounded


def test_help_names_paths_and_counts(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", "--help"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"Usage: mitas validate \[OPTIONS\] PATH\.\.\.", text), text
    assert main(["record", "--help"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"--episodes\s+N\s", text), text
    assert re.search(r"--out\s+-o\s+PATH\s", text), text


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"mitas {__version__}"


def test_log_progress_prints_plain_lines_off_a_terminal(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    with open(log, "w") as fh:
        console = Console(file=fh, force_terminal=False, width=200)
        with LogProgress(console=console, interval_s=0.0) as bar:
            job = bar.add_task("train", total=4, loss=0.5)
            for step in range(1, 5):
                bar.update(job, completed=step, loss=1.0 / step)
            bar.update(job, completed=4)  # completion is printed once
    lines = log.read_text().splitlines()
    assert lines[0].startswith("train: 1/4 (25%)"), lines
    assert lines[-1].startswith("train: 4/4 (100%)") and "loss 0.25" in lines[-1], lines
    assert len(lines) == 4 and all("\x1b" not in line for line in lines)  # no escape codes
    assert "ETA" in lines[1]


def test_log_progress_spaces_lines_by_the_interval(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    with open(log, "w") as fh:
        console = Console(file=fh, force_terminal=False, width=200)
        with LogProgress(console=console, interval_s=3600.0) as bar:
            job = bar.add_task("episodes", total=100)
            for _ in range(100):
                bar.advance(job)
    assert log.read_text().splitlines() == [
        line for line in log.read_text().splitlines() if line.startswith("episodes: 100/100")
    ]


def _record(tmp: Path, *flags: str) -> subprocess.CompletedProcess[str]:
    args = ["record", "--out", str(tmp), "--episodes", "2", "--task", "key_insertion"]
    return subprocess.run(
        [sys.executable, "-m", "mitas_cli.main", *flags, *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        env={"MITAS_PROGRESS_S": "0", "PATH": "/usr/bin:/bin"},
    )


def test_progress_reaches_a_log_and_quiet_silences_it(tmp_path: Path) -> None:
    proc = _record(tmp_path / "a")
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"recording key_insertion: 1/2 \(50%\)", proc.stderr), proc.stderr
    assert re.search(r"recording key_insertion: 2/2 \(100%\)", proc.stderr), proc.stderr
    quiet = _record(tmp_path / "b", "--quiet")
    assert quiet.returncode == 0, quiet.stderr
    assert "recording key_insertion" not in quiet.stderr
    assert "recorded 2 episode(s)" in quiet.stdout  # results still print
