"""Bad input: one clear message naming the file, a non-zero exit, and no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.episode.conftest import Written, rewrite, write_synthetic

ROOT = Path(__file__).resolve().parents[2]


def mitas(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mitas_cli.main", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Written:
    return write_synthetic(tmp_path_factory.mktemp("cli") / "ep.mcap", duration_s=1.0)


def assert_clean_failure(proc: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert proc.returncode != 0, proc.stdout
    text = proc.stdout + proc.stderr
    assert "Traceback" not in text, text
    for needle in needles:
        assert needle in text, text


def test_info_and_validate_accept_a_good_file(episode: Written) -> None:
    proc = mitas("info", "--json", str(episode.path))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["streams"]["gelsight"]["count"] == len(episode.times["gelsight"])
    assert data["metadata"]["mitas.episode"]["task"] == "synthetic"
    proc = mitas("validate", str(episode.path))
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_missing_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.mcap"
    for cmd in ("info", "validate"):
        proc = mitas(cmd, str(missing))
        assert_clean_failure(proc, str(missing), "no such episode file or folder")
        assert proc.returncode == 2  # a usage mistake, as the README's exit codes say


def test_not_mcap(tmp_path: Path) -> None:
    path = tmp_path / "notes.mcap"
    path.write_text("just text")
    assert_clean_failure(mitas("info", str(path)), str(path), "not an MCAP file")


def test_truncated(tmp_path: Path, episode: Written) -> None:
    path = tmp_path / "cut.mcap"
    path.write_bytes(episode.path.read_bytes()[:5000])
    assert_clean_failure(mitas("info", str(path)), str(path), "mitas recover")


def test_other_profile(tmp_path: Path, episode: Written) -> None:
    path = rewrite(episode.path, tmp_path / "ros.mcap", profile="ros1")
    assert_clean_failure(mitas("info", str(path)), str(path), "profile")


def test_newer_version(tmp_path: Path, episode: Written) -> None:
    path = rewrite(
        episode.path,
        tmp_path / "v9.mcap",
        metadata=lambda n, d: {**d, "format_version": "9.1"} if n == "mitas.episode" else d,
    )
    assert_clean_failure(mitas("info", str(path)), str(path), "format version 9.1")


def test_missing_streams(tmp_path: Path) -> None:
    w = write_synthetic(tmp_path / "ep.mcap", duration_s=1.0, streams=("wrist", "action"))
    assert_clean_failure(mitas("validate", str(w.path)), str(w.path), "stream gelsight")


def test_unwritable_output(tmp_path: Path, episode: Written) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    out = blocker / "fixed.mcap"
    assert_clean_failure(mitas("recover", str(episode.path), "-o", str(out)), "cannot write")


def test_recover_never_overwrites(tmp_path: Path, episode: Written) -> None:
    existing = tmp_path / "fixed.mcap"
    existing.write_bytes(b"precious")
    assert_clean_failure(mitas("recover", str(episode.path), "-o", str(existing)), "exists")
    assert existing.read_bytes() == b"precious"


def test_unknown_command_is_a_usage_error() -> None:
    proc = mitas("frobnicate")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr


def test_messages_with_brackets_are_printed_verbatim(tmp_path: Path) -> None:
    """Error text is not rich markup: ``[...]`` in a path (or in "mitas[extra]") survives."""
    missing = tmp_path / "rig[franka].toml"
    proc = mitas("info", str(missing))
    assert_clean_failure(proc, "rig[franka].toml")


def test_record_refuses_an_unknown_expert_and_expert_options_of_a_one_expert_task(
    tmp_path: Path,
) -> None:
    out = tmp_path / "demos"
    assert_clean_failure(
        mitas("record", "--out", str(out), "--expert", "nope"), "unknown key_insertion expert"
    )
    assert_clean_failure(
        mitas("record", "--out", str(out), "--task", "wiping", "--expert-push-mm", "1"),
        "has one expert",
    )
    assert not out.exists() or not any(out.iterdir())  # nothing written
