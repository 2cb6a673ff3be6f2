"""One output policy: an existing target is refused unless --overwrite; files appear whole."""

from __future__ import annotations

from pathlib import Path

import pytest

from mitas_cli.main import main
from mitas_data.errors import UsageError
from mitas_data.outputs import atomic_output, refuse_existing, temporary_name
from tests.episode.conftest import write_synthetic


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("ep") / "ep.mcap", duration_s=0.5).path


def test_viz_save_refuses_an_existing_file(
    episode: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.rrd"
    out.write_bytes(b"an earlier recording")
    assert main(["viz", str(episode), "--save", str(out), "--no-events"]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "exists" in err and "--overwrite" in err
    assert out.read_bytes() == b"an earlier recording"
    assert main(["viz", str(episode), "--save", str(out), "--no-events", "--overwrite"]) == 0
    assert out.read_bytes() != b"an earlier recording" and out.stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.rrd"]  # no temporary left


def test_demo_refuses_a_folder_with_an_earlier_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "episodes").mkdir()
    (tmp_path / "episodes" / "keep.txt").write_text("earlier results")
    assert main(["demo", "--out", str(tmp_path), "--train-steps", "0", "--episodes", "1"]) == 2
    assert "exists" in capsys.readouterr().err
    assert (tmp_path / "episodes" / "keep.txt").read_text() == "earlier results"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["episodes", "keep.txt"]


def test_atomic_output_keeps_the_old_file_until_the_new_one_is_whole(tmp_path: Path) -> None:
    target = tmp_path / "report.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_text("half of the new")
        assert not tmp.name.startswith("report") and tmp.suffix == ".csv"
        raise RuntimeError("killed while writing")
    assert target.read_text() == "old"
    assert not temporary_name(target).exists()
    with atomic_output(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new" and sorted(tmp_path.iterdir()) == [target]


def test_refuse_existing(tmp_path: Path) -> None:
    refuse_existing([tmp_path / "absent", tmp_path], overwrite=False)  # an empty folder is fine
    (tmp_path / "f").write_text("x")
    with pytest.raises(UsageError, match="exists"):
        refuse_existing([tmp_path], overwrite=False)
    refuse_existing([tmp_path], overwrite=True)


def test_ctrl_c_during_sim_recording_keeps_finished_episodes_only(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    from mitas_data.episode.validate import validate_episode

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "eps"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mitas_cli.main", "record", "--out", str(out), "--episodes", "50"],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a background job (nohup, `make test &`) starts with SIGINT ignored, which the child
        # would inherit: Python then never raises KeyboardInterrupt. A terminal's Ctrl-C is
        # what is tested, so the child starts with the default disposition.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 240
    while not (out / "episode_000001.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # while episode 2 is being recorded
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted:" in err and "finished episode(s)" in err, err
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.endswith(".partial")], names  # nothing half-written
    kept = int(err.split("kept ")[1].split()[0])
    assert kept >= 2 and names == [f"episode_{i:06d}.mcap" for i in range(kept)], (names, err)
    assert all(validate_episode(out / n) == [] for n in names)
