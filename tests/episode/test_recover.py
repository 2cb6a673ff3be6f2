"""``recover`` turns killed and truncated recordings into valid files, losing at most ~1 s."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from mitas_data.episode import EpisodeReader
from mitas_data.episode.recover import recover_episode
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import EpisodeWriteError, NotAnEpisodeError

from .conftest import T0, Written, write_synthetic

ROOT = Path(__file__).resolve().parents[2]


def test_cut_at_60_percent(tmp_path: Path) -> None:
    w = write_synthetic(tmp_path / "ep.mcap", duration_s=6.0)
    data = w.path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    assert validate_episode(cut)  # broken before
    report = recover_episode(cut, tmp_path / "fixed.mcap")
    assert not report.complete and report.bytes_lost > 0
    assert validate_episode(report.output) == []
    with EpisodeReader(report.output) as ep:
        assert ep.info.task == "synthetic"
        assert ep.outcome is not None and ep.outcome["recovered"] == "true"
        assert ep.reference("gelsight") is not None
        kept_end = ep.end_ns
        # every kept message is exactly what was written, in order
        times, _frames = ep.read_images("gelsight")
        n = len(times)
        assert times.tolist() == w.times["gelsight"][:n]
    # messages are interleaved in log time, so 60 % of the bytes ≈ 60 % of the time, minus one
    # flush interval (1 s) at most
    assert (kept_end - T0) / 1e9 >= 0.6 * 6.0 - 1.0 - 0.2


def test_complete_file_is_copied_whole(tmp_path: Path, good_episode: Written) -> None:
    report = recover_episode(good_episode.path, tmp_path / "copy.mcap")
    assert report.complete and report.bytes_lost == 0
    assert sum(report.kept.values()) == sum(len(t) for t in good_episode.times.values())
    assert validate_episode(report.output) == []


def test_recover_refuses_bad_input(tmp_path: Path, good_episode: Written) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(NotAnEpisodeError):
        recover_episode(junk, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()
    existing = tmp_path / "existing.mcap"
    existing.write_bytes(b"keep me")
    with pytest.raises(EpisodeWriteError, match="exists"):
        recover_episode(good_episode.path, existing)
    assert existing.read_bytes() == b"keep me"


def test_sigkill_mid_episode_loses_at_most_about_a_second(tmp_path: Path) -> None:
    target = tmp_path / "ep.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("slow_writer.py")), str(target)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    last = T0
    for line in proc.stdout:
        last = int(line)
        if last - T0 >= 3_500_000_000:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = tmp_path / "ep.mcap.partial"
    assert partial.exists() and not target.exists()
    report = recover_episode(partial)
    assert report.output == target
    assert validate_episode(target) == []
    with EpisodeReader(target) as ep:
        lost_s = (last - ep.end_ns) / 1e9
    assert lost_s <= 1.1, f"lost {lost_s:.3f} s"


def test_a_kill_mid_flush_ends_every_stream_together(tmp_path: Path) -> None:
    """A flush writes one chunk per stream; a kill after the first of them leaves that stream a
    second longer than the rest. Recovery ends every stream at the required streams' end."""
    from mcap.reader import make_reader

    w = write_synthetic(tmp_path / "ep.mcap", duration_s=2.6)
    with open(w.path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    last_group = [c for c in chunks if c.message_start_time >= T0 + 2_000_000_000]
    first = last_group[0]  # the first chunk of the last flush, then the kill
    cut = tmp_path / "killed.mcap.partial"
    cut.write_bytes(w.path.read_bytes()[: first.chunk_start_offset + first.chunk_length])
    report = recover_episode(cut, tmp_path / "fixed.mcap")
    assert not report.complete
    assert sum(report.trimmed.values()) > 0  # the extra second of one stream left out
    assert max(report.last_ns.values()) - min(report.last_ns.values()) < 200_000_000
    assert validate_episode(report.output) == []
    with EpisodeReader(report.output) as ep:
        assert ep.outcome is not None
        assert sum(int(v) for k, v in ep.outcome.items() if k.startswith("recovered_trimmed."))
