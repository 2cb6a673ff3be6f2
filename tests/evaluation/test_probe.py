"""``mitas probe``: the in-hand pose regressed from a run's features, per sensor and level."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mitas_cli.main import main
from mitas_data.data.dataset import WindowDataset
from mitas_data.data.privileged import CONTACT_TARGET, contact_forces, force_at
from mitas_data.episode import EpisodeReader
from mitas_data.errors import DataError
from mitas_data.evaluation.probe import LEVELS, TARGETS, probe_run, window_rows
from mitas_data.sim import make_env, record_sim
from mitas_data.training.config import TrainConfig
from mitas_data.training.loop import train
from tests.episode.conftest import write_synthetic


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("probe")
    record_sim(root / "eps", task="key_insertion", episodes=6, seed=3)
    cfg = TrainConfig(preset="tiny", sensors="V+G", steps=2, batch_size=4, val_fraction=0.0)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MITAS_CACHE_DIR", str(root / "cache"))
        train([root / "eps"], root / "run", cfg)
    return root / "eps", root / "run"


def test_probe_scores_every_sensor_and_level(
    sim_run: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    eps, run = sim_run
    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    report = probe_run(run, [eps], windows_per_episode=4, folds=3, out=tmp_path / "p.json")
    assert (report.episodes, report.windows) == (6, 24)
    assert set(report.scores) == {"wrist", "gelsight"}
    for levels in report.scores.values():
        assert tuple(levels) == LEVELS
        for by_target in levels.values():
            assert tuple(by_target) == (*TARGETS, "contact_force_n")  # the trace: per window
            assert all(math.isfinite(v.r2) and v.rms >= 0 and v.std > 0 for v in by_target.values())
    saved = json.loads((tmp_path / "p.json").read_text())
    assert saved["scores"]["gelsight"]["input"]["in_hand_yaw_deg"]["r2"] == pytest.approx(
        report.scores["gelsight"]["input"]["in_hand_yaw_deg"].r2
    )


def test_cli_probe_prints_the_table(
    sim_run: tuple[Path, Path],
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    eps, run = sim_run
    out = tmp_path / "probe.json"
    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    code = main(["probe", str(run), "--data", str(eps), "--windows", "2", "--folds", "2",
                 "-o", str(out)])  # fmt: skip
    assert code == 0 and out.exists()
    text = capsys.readouterr().out
    assert "gelsight" in text and "tokens" in text and "yaw_deg" in text
    assert "constant" not in text  # two windows: free at the reset, pushing at the end
    assert main(["probe", str(run), "--data", str(eps), "--windows", "1", "--folds", "2",
                 "-o", str(out)]) == 0  # fmt: skip
    rows = [line for line in capsys.readouterr().out.splitlines() if "tokens" in line]
    assert len(rows) == 2  # wrist, gelsight
    # at the reset every force is 0 N: its R² is undefined, not "no better than the mean"
    assert all(row.rstrip().endswith("— (constant)") for row in rows)
    assert all(row.count("(constant)") == 1 for row in rows)


def test_episodes_without_the_privileged_pose_are_refused(
    sim_run: tuple[Path, Path], tmp_path: Path
) -> None:
    _, run = sim_run
    real = write_synthetic(tmp_path / "real.mcap", duration_s=1.0).path
    with pytest.raises(DataError, match="in_hand_u_mm") as err:
        probe_run(run, [real])
    assert err.value.path == real
    assert main(["probe", str(run), "--data", str(real)]) == 1


def test_wiping_episodes_probe_the_erasers_in_hand_pose(
    sim_run: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Each sim task's privileged quantities (TARGET_SETS): wiping records the eraser's in-hand
    offset and tilt, not a key's yaw."""
    from mitas_data.evaluation.probe import TARGET_SETS

    _, run = sim_run
    record_sim(tmp_path / "wipe", task="wiping", episodes=4, seed=5)
    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    report = probe_run(run, [tmp_path / "wipe"], windows_per_episode=3, folds=2)
    assert report.targets == {**TARGET_SETS["wiping"], **CONTACT_TARGET}
    assert tuple(report.scores["gelsight"]["input"]) == (
        "in_hand_u_mm",
        "in_hand_tilt_deg",
        "contact_force_n",
    )
    assert report.to_json()["targets"] == {
        "in_hand_u_mm": "mm",
        "in_hand_tilt_deg": "deg",
        "contact_force_n": "N",
    }


def test_the_contact_trace_is_the_sims_force_at_each_pose(
    sim_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """The per-window target: the contact force the sim had at each logged pose, stepped
    again here independently, and looked up at a window's time (last pose at or before it)."""
    eps, _ = sim_run
    first = sorted(eps.glob("*.mcap"))[0]
    times, forces = contact_forces(first)
    with EpisodeReader(first) as ep:
        seed, n_poses = int(ep.info.extra["seed"]), ep.streams["ee_pose"].count
    env = make_env("key_insertion", seed=0)
    env.reset(seed=seed)
    again = [env.task.force_n]
    done = False
    while not done:
        done = env.step(env.expert_action()).done
        again.append(env.task.force_n)
    assert len(forces) == len(times) == n_poses == len(again)
    np.testing.assert_allclose(forces, again, rtol=1e-2, atol=1e-3)  # written to 3 digits
    assert forces[0] == 0.0 and forces[-1] > 0.0  # free at the reset, pushing in at the end
    mid = (times[3] + times[4]) // 2
    assert force_at((times, forces), np.array([times[0] - 1, times[3], mid])).tolist() == [
        0.0,
        forces[3],
        forces[3],
    ]
    real = write_synthetic(tmp_path / "real.mcap", duration_s=1.0).path
    with pytest.raises(DataError, match="contact_force_n") as err:
        contact_forces(real)
    assert err.value.path == real


def test_probed_rows_are_spread_from_each_episodes_first_window(
    sim_run: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """``--windows 1`` probes the reset window of each episode (the wrist camera's blindness
    check); more windows run from the first to the last, and None takes every window."""
    eps, _ = sim_run
    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    ds = WindowDataset(sorted(eps.glob("*.mcap")), sensors="V+G")
    per = [ds.episode_rows(e) for e in range(len(ds.episodes))]
    assert window_rows(ds, 1).tolist() == [r[0] for r in per]
    three = window_rows(ds, 3).reshape(len(per), 3)
    assert three[:, 0].tolist() == [r[0] for r in per]
    assert three[:, -1].tolist() == [r[-1] for r in per]
    assert np.all(np.diff(three, axis=1) > 0)
    assert window_rows(ds, None).tolist() == list(range(len(ds)))
