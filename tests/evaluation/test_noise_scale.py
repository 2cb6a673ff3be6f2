"""``mitas eval --noise-scale``: the flow's start noise scaled in closed-loop planning."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mitas_cli.main import main
from mitas_data.data.dataset import WindowDataset
from mitas_data.errors import ConfigError
from mitas_data.evaluation.closed_loop import evaluate_sim
from mitas_data.evaluation.onnx_policy import OnnxPolicy, check_noise_scale
from mitas_data.evaluation.planners import TorchPlanner
from mitas_data.evaluation.runs import load_run
from mitas_data.functional import minmax_unnormalize
from mitas_data.sim.record import episode_seed
from mitas_data.training.sampling import step_generator

from .conftest import train_tiny_run


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(episodes, run, exported .onnx): a tiny V+G run with non-trivial weights."""
    root = tmp_path_factory.mktemp("noise")
    return train_tiny_run(root, sensors="V+G", episodes=2, seed=11, model_options={})


def _obs(eps: Path, sensors: tuple[str, ...]) -> dict[str, np.ndarray]:
    ds = WindowDataset(eps, sensors="V+G", cache_dir=eps.parent / "cache")
    item = ds[len(ds) // 2]
    return {s: np.asarray(item[s], np.float32) for s in sensors}


def test_scale_one_is_the_sampling_as_before_and_zero_ignores_the_seed(
    trained: tuple[Path, Path, Path],
) -> None:
    eps, run, _ = trained
    loaded = load_run(run)
    planner = TorchPlanner(loaded)
    obs = _obs(eps, planner.sensors)
    # scale 1: what policy.sample draws from the same (seed, index) generator
    batch = {k: torch.from_numpy(v)[None] for k, v in obs.items()}
    with torch.no_grad():
        ref = loaded.policy.sample(batch, steps=4, generator=step_generator(5, 2, 3))
    ref_acts = minmax_unnormalize(ref[0].numpy(), loaded.stats.action.min, loaded.stats.action.max)
    one = planner.plan(obs, seed=5, index=2, flow_steps=4)
    np.testing.assert_array_equal(one, ref_acts.astype(np.float64))
    assert np.abs(planner.plan(obs, seed=6, index=2, flow_steps=4) - one).max() > 1e-6
    # scale 0: the flow from x0 = 0, the same chunk whatever the seed
    z = [
        planner.plan(obs, seed=s, index=i, flow_steps=4, noise_scale=0.0)
        for s, i in ((5, 2), (9, 0))
    ]
    np.testing.assert_array_equal(z[0], z[1])
    with torch.no_grad():
        x0 = torch.zeros(1, loaded.policy.config.horizon, loaded.policy.config.action_dim)
        zero = loaded.policy.sample(batch, steps=4, noise=x0)
    np.testing.assert_allclose(
        z[0], minmax_unnormalize(zero[0].numpy(), loaded.stats.action.min, loaded.stats.action.max)
    )
    half = planner.plan(obs, seed=5, index=2, flow_steps=4, noise_scale=0.5)
    assert np.abs(half - one).max() > 1e-6 and np.abs(half - z[0]).max() > 1e-6


def test_the_exported_policy_scales_its_noise_the_same_way(
    trained: tuple[Path, Path, Path],
) -> None:
    eps, run, onnx_path = trained
    policy = OnnxPolicy(onnx_path)
    obs = _obs(eps, policy.sensors)
    z = [policy.plan(obs, seed=s, index=i, noise_scale=0.0) for s, i in ((1, 0), (4, 3))]
    np.testing.assert_array_equal(z[0], z[1])
    torch_zero = TorchPlanner(load_run(run)).plan(
        obs, seed=0, index=0, flow_steps=4, noise_scale=0.0
    )
    np.testing.assert_allclose(z[0], torch_zero, atol=1e-4)
    assert np.abs(policy.plan(obs, seed=1, index=0) - z[0]).max() > 1e-6


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_a_negative_or_non_finite_scale_is_refused(bad: float) -> None:
    with pytest.raises(ConfigError, match="noise_scale"):
        check_noise_scale(bad)


def test_eval_sim_records_the_scale_and_the_cli_takes_it(
    trained: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    eps, run, _ = trained
    with pytest.raises(ConfigError, match="noise_scale"):
        evaluate_sim(run, episodes=1, out=tmp_path / "bad", max_steps=2, noise_scale=-1.0)
    assert not (tmp_path / "bad").exists() or not list((tmp_path / "bad").iterdir())
    res = evaluate_sim(
        run, episodes=1, out=tmp_path / "a", max_steps=6, flow_steps=4, noise_scale=0.0
    )
    assert res.noise_scale == 0.0
    assert json.loads((tmp_path / "a" / "eval_sim.json").read_text())["noise_scale"] == 0.0
    args = ["eval", str(run), "--sim", "--episodes", "1", "--flow-steps", "4", "--seed", "3"]
    assert main([*args, "-o", str(tmp_path / "b"), "--noise-scale", "0.5"]) == 0
    assert "start noise x0.5" in " ".join(capsys.readouterr().out.split())
    summary = json.loads((tmp_path / "b" / "eval_sim.json").read_text())
    assert summary["noise_scale"] == 0.5
    # the protocol travels with the result: n_act (default 2), K, and the reset seed
    assert (summary["n_act"], summary["flow_steps"], summary["seed"]) == (2, 4, 3)
    assert [r["seed"] for r in summary["rollouts"]] == [episode_seed(3, 0)]
    assert main([*args, "-o", str(tmp_path / "c"), "--noise-scale", "-1"]) == 2
    assert not (tmp_path / "c").exists()
    assert main(["eval", str(run), "--data", str(eps), "--noise-scale", "0"]) == 2
    assert "--noise-scale applies to closed-loop rollouts" in capsys.readouterr().err
