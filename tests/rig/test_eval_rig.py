"""``mitas eval RUN --rig dry-run.toml``: a trained policy closed-loop at 15 Hz through the rig's
sources and robot, each rollout a valid episode."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mitas_cli.main import main
from mitas_data.episode import EpisodeReader
from mitas_data.episode.validate import validate_episode

from .conftest import DRY_RUN


def test_policy_runs_closed_loop_on_the_dry_run_rig(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mitas_data.sim import record_sim
    from mitas_data.training.config import TrainConfig
    from mitas_data.training.loop import train

    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    (sim,) = record_sim(tmp_path / "sim", episodes=1, seed=5)
    run = tmp_path / "tiny"
    train([sim.path], run, TrainConfig(steps=2, batch_size=4, val_fraction=0.0))
    out = tmp_path / "eval"
    args = ["eval", str(run), "--rig", str(DRY_RUN), "--episodes", "1", "--duration", "2"]
    assert main([*args, "--out", str(out), "--flow-steps", "4"]) == 0
    summary = json.loads((out / "eval_rig.json").read_text())
    assert summary["episodes"] == 1 and summary["rig"] == "dry-run"
    assert summary["noise_scale"] == 1.0
    path = out / "episode_000000.mcap"
    assert summary["rollouts"][0]["path"] == str(path)
    assert validate_episode(path) == []
    with EpisodeReader(path) as ep:
        assert ep.info.operator == "policy:tiny" and ep.info.extra["run"] == str(run)
        actions = ep.read_actions().delta
        assert 25 <= len(actions) <= 33  # 15 Hz for 2 s
        assert (abs(actions[:, :3]) <= 0.075).all() and (abs(actions[:, 3]) <= 0.15).all()
        assert abs(actions).sum() > 0  # the policy acted (an untrained one moves at random)


def test_exported_policy_runs_closed_loop_on_the_dry_run_rig(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mitas_data.evaluation.onnx_export import export_onnx
    from mitas_data.sim import record_sim
    from mitas_data.training.config import TrainConfig
    from mitas_data.training.loop import train

    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path / "cache"))
    (sim,) = record_sim(tmp_path / "sim", episodes=1, seed=5)
    train([sim.path], tmp_path / "tiny", TrainConfig(steps=2, batch_size=4, val_fraction=0.0))
    policy = tmp_path / "policy.onnx"
    export_onnx(tmp_path / "tiny", policy, flow_steps=4)
    out = tmp_path / "eval"
    args = ["eval", str(policy), "--rig", str(DRY_RUN), "--episodes", "1", "--duration", "2"]
    assert main([*args, "--out", str(out), "--flow-steps", "4", "--noise-scale", "0"]) == 0
    assert json.loads((out / "eval_rig.json").read_text())["noise_scale"] == 0.0
    path = out / "episode_000000.mcap"
    assert validate_episode(path) == []
    with EpisodeReader(path) as ep:
        assert ep.info.operator == "policy:policy.onnx"
        actions = ep.read_actions().delta
        assert 25 <= len(actions) <= 33 and abs(actions).sum() > 0
