"""Crash safety of a live recording, in a real subprocess: SIGKILL leaves every finished episode
intact and the current one recoverable to all but its last ~1 s; Ctrl-C (SIGINT) finishes the
current episode cleanly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mitas_data.episode import EpisodeReader
from mitas_data.episode.recover import recover_episode
from mitas_data.episode.validate import ValidationOptions, validate_episode

from .conftest import DRY_RUN, ROOT

# The recorder runs in a subprocess beside pytest on a shared 2-core machine: a source thread
# may be descheduled for longer than the default 0.1 s gap limit; rates and content still count.
LOADED = ValidationOptions(min_gap_s=0.5)


def _record(out: Path, *args: str) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "mitas_cli.main", "record", "--rig", str(DRY_RUN)]
    cmd += ["--out", str(out), "--no-keys", *args]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _wait_for(path: Path, proc: subprocess.Popen[bytes], timeout: float = 60.0) -> float:
    end = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(proc.stderr.read().decode() if proc.stderr else "exited")
        if time.monotonic() > end:
            raise AssertionError(f"{path} did not appear")
        time.sleep(0.02)
    return time.monotonic()


def test_sigkill_keeps_finished_episodes_and_the_current_one_recovers(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = _record(out, "--episodes", "3", "--duration", "2.5")
    try:
        second = out / "episode_000001.mcap.partial"
        appeared = _wait_for(second, proc)
        time.sleep(2.0)
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    first = out / "episode_000000.mcap"
    assert validate_episode(first, options=LOADED) == []
    assert not (out / "episode_000001.mcap").exists()
    report = recover_episode(second)
    assert not report.complete
    assert validate_episode(report.output, options=LOADED) == []
    with EpisodeReader(report.output) as ep:
        span = ep.streams["evetac"].duration_s
        assert ep.records["mitas.outcome"]["recovered"] == "true"
        assert ep.info.episode_index == 1 and ep.reference("gelsight") is not None
    # all but the last ~1 s (one flush period) of what was recorded before the kill
    recorded = killed - appeared
    assert recorded - 1.5 < span <= recorded + 0.1, (span, recorded)


def test_ctrl_c_finishes_the_current_episode_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = _record(out, "--episodes", "3", "--duration", "60")
    try:
        _wait_for(out / "episode_000000.mcap.partial", proc)
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    assert sorted(p.name for p in out.iterdir()) == ["episode_000000.mcap"]
    path = out / "episode_000000.mcap"
    assert validate_episode(path, options=LOADED) == []
    with EpisodeReader(path) as ep:
        assert ep.records["mitas.outcome"]["stop_reason"] == "interrupted"
        assert 1.0 < ep.streams["evetac"].duration_s < 5.0
