"""``recover`` keeps every message that is complete on disk, validates what it writes, refuses
what is not an episode (nothing written), and moves the unfinished source aside."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.records import Channel, Chunk
from mcap.stream_reader import StreamReader, breakup_chunk

from mitas_cli.main import main as cli
from mitas_data.episode import EpisodeReader
from mitas_data.episode.recover import recover_episode
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import EpisodeError, EpisodeWriteError, NotAnEpisodeError

from .conftest import T0, Written, write_synthetic
from .fuzz import write_lagged

ROOT = Path(__file__).resolve().parents[2]


def complete_on_disk(path: Path, nbytes: int) -> dict[str, list[tuple[int, int, int, bytes]]]:
    """Per stream, the messages of ``path`` in chunks lying wholly in its first ``nbytes``:
    (log time, publish time, sequence, payload)."""
    streams: dict[int, str] = {}
    out: dict[str, list[tuple[int, int, int, bytes]]] = {}
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Channel):
                streams[record.id] = record.metadata["mitas.stream"]
            elif isinstance(record, Chunk) and f.tell() <= nbytes:
                for m in breakup_chunk(record):
                    key = (m.log_time, m.publish_time, m.sequence, bytes(m.data))
                    out.setdefault(streams[m.channel_id], []).append(key)
    return out


def recovered_messages(path: Path) -> dict[str, list[tuple[int, int, int, bytes]]]:
    with EpisodeReader(path) as ep:
        return {
            s: [(m.log_time, m.publish_time, m.sequence, bytes(m.data)) for m in ep.iter_raw(s)]
            for s in ep.streams
            if ep.streams[s].count
        }


def chunk_ends(path: Path) -> list[int]:
    """End offset of every chunk record, in file order."""
    ends = []
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                ends.append(f.tell())
    return ends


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
        times, _frames = ep.read_images("gelsight")
        assert times.tolist() == w.times["gelsight"][: len(times)]
    assert (kept_end - T0) / 1e9 >= 0.6 * 6.0 - 1.0 - 0.2
    # a cut .mcap is moved aside too, under a name validate does not look at
    assert report.moved_to == tmp_path / "cut.mcap.bak" and not cut.exists()
    assert report.moved_to.read_bytes() == data[: int(len(data) * 0.6)]


def test_each_stream_keeps_its_own_complete_chunks(tmp_path: Path) -> None:
    """A kill mid-flush (inside the third chunk of a flush) leaves two streams a chunk longer
    than the rest: each keeps exactly what was complete on disk, lagged log times included."""
    src = write_lagged(tmp_path / "ep.mcap", duration_s=3.6)
    ends = chunk_ends(src)
    with EpisodeReader(src) as ep:
        n_streams = len(ep.streams)
    group = ends[2 * n_streams : 3 * n_streams]  # the flush at 2 s, one chunk per stream
    nbytes = group[1] + (group[2] - group[1]) // 2
    broken = tmp_path / "killed.mcap.partial"
    broken.write_bytes(src.read_bytes()[:nbytes])
    report = recover_episode(broken, tmp_path / "fixed.mcap")
    assert not report.complete and report.trimmed == {}
    on_disk = complete_on_disk(src, nbytes)
    assert recovered_messages(report.output) == on_disk
    last = sorted({v[-1][0] for v in on_disk.values()})
    assert last[-1] - last[0] > 800_000_000  # the streams really end a chunk apart
    assert validate_episode(report.output) == []


def test_cut_in_first_second_fails_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = write_lagged(tmp_path / "ep.mcap", duration_s=2.5)
    ends = chunk_ends(src)
    broken = tmp_path / "ep.mcap.partial"
    src.rename(tmp_path / "original.mcap")
    data = (tmp_path / "original.mcap").read_bytes()[: ends[2] + 10]  # 3 chunks of the first 1 s
    broken.write_bytes(data)
    with pytest.raises(EpisodeError, match=r"not a valid episode.*wrist") as err:
        recover_episode(broken)
    assert err.value.path == broken
    assert not (tmp_path / "ep.mcap").exists() and broken.read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.mcap.partial", "original.mcap"]
    broken.write_bytes(data[:200])  # not even one chunk: header and metadata only
    assert cli(["recover", str(broken)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert str(broken) in lines[0] and "nothing to recover" in lines[0]
    assert "Traceback" not in "".join(lines)
    assert not (tmp_path / "ep.mcap").exists() and broken.read_bytes() == data[:200]


def test_short_recording_trims_at_most_one_chunk(tmp_path: Path) -> None:
    """Cut early, the streams' own ends break validity rule 6 (shared span ≥ 50 %): the last
    streams are trimmed just enough, each within its last chunk."""
    src = write_lagged(tmp_path / "src.mcap", duration_s=3.0)
    ends = chunk_ends(src)
    with EpisodeReader(src) as ep:
        n_streams = len(ep.streams)
    nbytes = ends[n_streams + 1] + 3  # the first second of all, then two streams' next chunk
    broken = tmp_path / "ep.mcap.partial"
    broken.write_bytes(src.read_bytes()[:nbytes])
    on_disk = complete_on_disk(src, nbytes)
    report = recover_episode(broken)
    assert validate_episode(report.output) == [] and sum(report.trimmed.values()) > 0
    kept = recovered_messages(report.output)
    assert set(kept) == set(on_disk)
    for stream, messages in on_disk.items():
        assert kept[stream] == messages[: len(kept[stream])]  # a prefix, in order
        lost = messages[len(kept[stream]) :]
        assert len(lost) == report.trimmed.get(stream, 0)
        assert all(m[0] > T0 + 1_000_000_000 for m in lost)  # only from the second chunk
    with EpisodeReader(report.output) as ep:
        assert ep.outcome is not None
        trimmed = {k: int(v) for k, v in ep.outcome.items() if k.startswith("recovered_trimmed.")}
        assert trimmed == {f"recovered_trimmed.{k}": v for k, v in report.trimmed.items()}


def test_folder_validates_after_recover(
    tmp_path: Path, good_episode: Written, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "episodes"
    folder.mkdir()
    (folder / "good.mcap").write_bytes(good_episode.path.read_bytes())
    src = write_lagged(tmp_path / "ep.mcap", duration_s=3.0)
    data = src.read_bytes()[: int(src.stat().st_size * 0.8)]
    broken = folder / "ep.mcap.partial"
    broken.write_bytes(data)
    assert cli(["validate", str(folder)]) == 1
    assert cli(["recover", str(broken)]) == 0
    out = capsys.readouterr().out
    assert "moved the source aside" in out and "ep.mcap.partial.bak" in out
    assert (folder / "ep.mcap.partial.bak").read_bytes() == data  # the only copy, kept
    assert not broken.exists() and validate_episode(folder / "ep.mcap") == []
    assert cli(["validate", str(folder)]) == 0
    # a second .partial of the same name is moved aside under a fresh name, nothing replaced
    broken.write_bytes(data)
    assert cli(["recover", str(broken), "-o", str(folder / "again.mcap")]) == 0
    assert (folder / "ep.mcap.partial.1.bak").read_bytes() == data
    assert cli(["validate", str(folder)]) == 0


def test_keep_source_and_aborted_partial(tmp_path: Path) -> None:
    w = write_synthetic(tmp_path / "ep.mcap", duration_s=2.0)
    broken = tmp_path / "cut.mcap.partial"
    broken.write_bytes(w.path.read_bytes()[: int(w.path.stat().st_size * 0.9)])
    report = recover_episode(broken, keep_source=True)
    assert report.moved_to is None and broken.exists()
    # an aborted recording is complete but still under its .partial name: moved aside too
    aborted = tmp_path / "aborted.mcap.partial"
    aborted.write_bytes(w.path.read_bytes())
    report = recover_episode(aborted)
    assert report.complete and report.moved_to == tmp_path / "aborted.mcap.partial.bak"
    assert validate_episode(tmp_path / "aborted.mcap") == []


def test_rates_and_gaps_are_the_recordings_own(tmp_path: Path) -> None:
    """A recording whose rate is off (as under load) is salvaged; validate still says so."""
    w = write_synthetic(tmp_path / "ep.mcap", duration_s=3.0, declared={"gelsight": 40.0})
    broken = tmp_path / "ep.mcap.partial"
    broken.write_bytes(w.path.read_bytes()[: int(w.path.stat().st_size * 0.8)])
    w.path.unlink()
    report = recover_episode(broken)
    problems = validate_episode(report.output)
    assert [p.stream for p in problems] == ["gelsight"] and "rate" in problems[0].message


def test_complete_file_is_copied_whole(tmp_path: Path, good_episode: Written) -> None:
    report = recover_episode(good_episode.path, tmp_path / "copy.mcap")
    assert report.complete and report.bytes_lost == 0 and report.moved_to is None
    assert good_episode.path.exists()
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
    assert report.output == target and report.moved_to is not None
    assert validate_episode(target) == []
    with EpisodeReader(target) as ep:
        lost_s = (last - ep.end_ns) / 1e9
    assert lost_s <= 1.1, f"lost {lost_s:.3f} s"
