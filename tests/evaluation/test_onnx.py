"""``mitas export onnx``: one graph per policy, equal to PyTorch, runnable without torch."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from mitas_cli.main import main
from mitas_data.data.dataset import WindowDataset, find_episodes
from mitas_data.errors import (
    CheckpointError,
    DataError,
    ExportError,
    OutputExistsError,
    UsageError,
)
from mitas_data.evaluation.onnx_export import export_onnx
from mitas_data.evaluation.onnx_policy import OnnxPolicy
from mitas_data.evaluation.runs import load_run
from mitas_data.functional import minmax_unnormalize
from mitas_data.sim import record_sim

from .conftest import train_tiny_run


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(episodes, run, exported .onnx): a tiny V+G+E run with the mean prior, trained at a
    high learning rate for a few steps so that every layer holds non-trivial weights."""
    root = tmp_path_factory.mktemp("onnx")
    return train_tiny_run(
        root, sensors="V+G+E", episodes=3, seed=5, model_options={"mean_prior": True}
    )


def _torch_chunk(
    loaded: Any, one: dict[str, np.ndarray], noise: np.ndarray, *, steps: int, cached: bool = True
) -> np.ndarray:
    """The torch policy's normalised chunk for one observation and start noise."""
    with torch.no_grad():
        obs = {s: torch.from_numpy(v) for s, v in one.items()}
        chunk = loaded.policy.sample(obs, steps=steps, noise=torch.from_numpy(noise), cached=cached)
    return np.asarray(chunk.numpy())


def test_exported_graph_equals_the_policy_on_recorded_windows(
    trained: tuple[Path, Path, Path],
) -> None:
    eps, run, onnx_path = trained
    loaded = load_run(run)
    policy = OnnxPolicy(onnx_path, threads=1)
    assert policy.sensors == loaded.sensors and policy.flow_steps == 4
    assert policy.window == loaded.window
    ds = WindowDataset(find_episodes([eps]), sensors=loaded.sensors, config=loaded.window,
                       stats=loaded.stats)  # fmt: skip
    rows = list(range(0, len(ds), max(1, len(ds) // 8)))[:8]
    batch = ds.batch(rows)
    obs = {s: np.asarray(batch[s], np.float32) for s in loaded.sensors}
    noise = policy.noise(7, 0)
    got = []
    for i in range(len(rows)):
        one = {s: v[i : i + 1] for s, v in obs.items()}
        chunk, actions = policy.run(one, noise)
        want = _torch_chunk(loaded, one, noise, steps=4)
        assert np.abs(chunk - want).max() < 1e-4
        lo, hi = policy.action_min, policy.action_max
        np.testing.assert_allclose(actions, minmax_unnormalize(chunk, lo, hi), rtol=1e-5, atol=1e-7)
        got.append(chunk)
    # not trivially equal: the chunk depends on the observation and the head moved the noise
    assert np.abs(got[0] - got[-1]).max() > 1e-3 and np.abs(got[0] - noise).max() > 1e-2
    planned = policy.plan({s: v[-1] for s, v in obs.items()}, seed=7, index=0)
    np.testing.assert_allclose(planned, actions[0], rtol=1e-5, atol=1e-7)


EVIDENCE_RUN = (
    Path(__file__).resolve().parents[2]
    / "docs"
    / "evidence"
    / "key_insertion-dagger"
    / "V+G+E-dagger2"
)


@pytest.fixture(scope="module")
def evidence_export(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(episodes, exported .onnx) of the committed V+G+E evidence checkpoint, K = 10 as deployed."""
    root = tmp_path_factory.mktemp("onnx-evidence")
    record_sim(root / "eps", task="key_insertion", episodes=2, seed=11)
    export_onnx(EVIDENCE_RUN, root / "policy.onnx", flow_steps=10)
    return root / "eps", root / "policy.onnx"


@pytest.mark.parametrize(("runtime", "tol"), [("openvino", 1e-4), ("openvino-bf16", 1e-2)])
def test_openvino_runs_the_same_file_within_its_tolerance_on_recorded_windows(
    evidence_export: tuple[Path, Path], runtime: str, tol: float, tmp_path: Path
) -> None:
    """Issue 18's accuracy check on a trained policy (the committed V+G+E evidence checkpoint):
    the chunk of the float32 torch reference path against the exported graph in OpenVINO,
    float32 (rounding only) and bf16 compute with the image stems in float32 (allowed: 1e-2 in
    normalised units), over 16 recorded windows, each with its own start noise."""
    from mitas_data.evaluation.onnx_policy import native_bf16

    eps, onnx_path = evidence_export
    loaded = load_run(EVIDENCE_RUN)
    bf16 = runtime == "openvino-bf16" and native_bf16()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        policy = OnnxPolicy(onnx_path, threads=1, runtime=runtime)
    # bf16 is used where the CPU computes it natively; elsewhere a warning says float32 runs
    assert policy.bf16 == bf16
    fallback = runtime == "openvino-bf16" and not bf16
    assert any("no native bfloat16" in str(w.message) for w in caught) == fallback
    assert policy.runtime == runtime and policy.sensors == loaded.sensors
    assert policy.flow_steps == 10 and policy.window == loaded.window
    ds = WindowDataset(find_episodes([eps]), sensors=loaded.sensors, config=loaded.window,
                       stats=loaded.stats, cache_dir=tmp_path / "cache")  # fmt: skip
    rows = [round(i * (len(ds) - 1) / 15) for i in range(16)]
    batch = ds.batch(rows)
    obs = {s: np.asarray(batch[s], np.float32) for s in loaded.sensors}
    worst, got = 0.0, []
    for i in range(len(rows)):
        noise = policy.noise(3, i)
        one = {s: v[i : i + 1] for s, v in obs.items()}
        chunk, actions = policy.run(one, noise)
        want = _torch_chunk(loaded, one, noise, steps=10, cached=False)
        worst = max(worst, float(np.abs(chunk - want).max()))
        lo, hi = policy.action_min, policy.action_max
        np.testing.assert_allclose(actions, minmax_unnormalize(chunk, lo, hi), rtol=1e-5, atol=1e-6)
        got.append(chunk)
    assert worst <= tol
    assert np.abs(got[0] - got[-1]).max() > 1e-2  # the chunks depend on the observation


def test_the_bf16_runtime_cuts_the_graph_at_the_image_stems_token_outputs(
    trained: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    import onnx

    from mitas_data.evaluation.onnx_policy import F32_STEMS, _split

    outputs = [o.name for o in onnx.load(str(trained[2])).graph.output]
    assert outputs == ["chunk", "actions", "tokens.wrist", "tokens.gelsight", "tokens.evetac"]
    stems, rest = _split(trained[2], list(F32_STEMS), tmp_path)
    a, b = onnx.load(str(stems)).graph, onnx.load(str(rest)).graph
    assert [i.name for i in a.input] == ["wrist", "gelsight"]
    assert [o.name for o in a.output] == ["tokens.wrist", "tokens.gelsight"]
    assert sorted(i.name for i in b.input) == sorted(
        ["tokens.wrist", "tokens.gelsight", "evetac", "noise"]
    )
    assert not {"wrist", "gelsight"} & {n for node in b.node for n in node.input}


def test_unknown_runtime_or_a_runtime_for_a_run_folder_is_refused(
    trained: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mitas_data.errors import ConfigError
    from mitas_data.evaluation.planners import load_planner

    _, run, onnx_path = trained
    with pytest.raises(ConfigError, match="unknown runtime 'tvm'; one of onnxruntime"):
        OnnxPolicy(onnx_path, runtime="tvm")
    with pytest.raises(UsageError, match="exported policy"):
        load_planner(run, runtime="openvino")
    sim = tmp_path / "sim"
    assert main(["eval", str(run), "--sim", "--runtime", "openvino", "-o", str(sim)]) == 2
    assert "--runtime applies to an exported policy" in capsys.readouterr().err
    argv = ["eval", str(onnx_path), "--sim", "--runtime", "tvm", "-o", str(sim)]
    assert main(argv) == 2
    assert "unknown runtime" in capsys.readouterr().err
    assert not sim.exists()


def test_exported_policy_runs_without_torch(
    trained: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    """The policy class (both runtimes) and the whole `mitas eval policy.onnx --sim` path,
    torch unimportable."""
    _, _, onnx_path = trained
    code = f"""
import sys
sys.modules["torch"] = None  # any import of torch fails
import numpy as np
from mitas_data.evaluation.onnx_policy import OnnxPolicy
from mitas_data.sensors import INPUT_SHAPES
p = OnnxPolicy({str(onnx_path)!r}, threads=1)
obs = {{s: np.zeros(INPUT_SHAPES[s], np.float32) for s in p.sensors}}
print(p.plan(obs, seed=0).shape)
q = OnnxPolicy({str(onnx_path)!r}, threads=1, runtime="openvino-bf16")
print(q.plan(obs, seed=0).shape)
from mitas_cli.main import main
code = main(["eval", {str(onnx_path)!r}, "--sim", "--episodes", "1", "--flow-steps", "4",
             "--threads", "1", "-o", {str(tmp_path / "sim")!r}])
sys.exit(code)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[:2] == ["(16, 4)", "(16, 4)"]
    assert json.loads((tmp_path / "sim" / "eval_sim.json").read_text())["episodes"] == 1


def test_observations_of_another_sensor_set_or_shape_are_refused(
    trained: tuple[Path, Path, Path],
) -> None:
    from mitas_data.sensors import INPUT_SHAPES

    policy = OnnxPolicy(trained[2])
    good = {s: np.zeros(INPUT_SHAPES[s], np.float32) for s in policy.sensors}
    with pytest.raises(DataError, match="needs a 'evetac'") as err:
        policy.plan({k: v for k, v in good.items() if k != "evetac"})
    assert err.value.stream == "evetac"
    shape = r"gelsight has shape \(6, 60, 80\), policy.onnx takes \(B, 6, 120, 160\)"
    with pytest.raises(DataError, match=shape):
        policy.plan({**good, "gelsight": np.zeros((6, 60, 80), np.float32)})
    with pytest.raises(DataError, match="takes wrist, gelsight, evetac"):
        policy.plan({**good, "depth": np.zeros((1,), np.float32)})
    with pytest.raises(DataError, match="noise"):
        policy.run({k: v[None] for k, v in good.items()}, np.zeros((1, 8, 4), np.float32))
    with pytest.raises(DataError, match="one per call"):
        policy.run({k: np.stack([v, v]) for k, v in good.items()}, policy.noise(0))


def test_sim_rollout_of_the_exported_policy_is_a_valid_episode(
    trained: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    from mitas_data.episode.validate import validate_episode
    from mitas_data.evaluation.closed_loop import evaluate_sim

    res = evaluate_sim(trained[2], episodes=1, out=tmp_path, flow_steps=4, max_steps=12, threads=1)
    assert res.episodes == 1
    assert validate_episode(res.rollouts[0].path) == []
    summary = json.loads((tmp_path / "eval_sim.json").read_text())
    assert summary["episodes"] == 1
    with pytest.raises(Exception, match="K = 4"):
        evaluate_sim(trained[2], episodes=1, out=tmp_path / "k", flow_steps=10, max_steps=4)


def test_missing_foreign_or_existing_targets_write_nothing(
    trained: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    _, run, onnx_path = trained
    target = tmp_path / "p.onnx"
    with pytest.raises(UsageError, match="no such run"):
        export_onnx(tmp_path / "no-run", target)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "meta.json").write_text('{"format": "something else"}')
    with pytest.raises(CheckpointError):
        export_onnx(foreign, target)
    assert not target.exists() and not list(tmp_path.glob(".p.onnx*"))
    before = onnx_path.read_bytes()
    with pytest.raises(OutputExistsError):
        export_onnx(run, onnx_path)
    assert onnx_path.read_bytes() == before
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a graph")
    with pytest.raises(ExportError, match="not an ONNX model"):
        OnnxPolicy(junk)


def test_cli_export_and_eval_of_an_exported_policy(
    trained: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    eps, run, _ = trained
    out = tmp_path / "cli.onnx"
    assert main(["export", "onnx", str(run), "-o", str(out), "--flow-steps", "2"]) == 0
    # the console wraps long lines (a long tmp path): compare with whitespace collapsed
    assert "V+G+E, K = 2" in " ".join(capsys.readouterr().out.split())
    assert OnnxPolicy(out).flow_steps == 2
    assert main(["export", "onnx", str(run), "-o", str(out)]) == 2  # exists
    assert main(["eval", str(out), "--data", str(eps)]) == 2
    assert "need the run folder" in capsys.readouterr().err


def test_graph_denormalises_a_constant_action_dimension_to_its_value() -> None:
    from mitas_data.evaluation.onnx_export import UnrolledPlan
    from mitas_data.model import build_model, preset
    from mitas_data.sensors import INPUT_SHAPES

    policy = build_model(preset("tiny", sensors="V")).eval()
    lo = np.array([-0.01, 0.002, -0.01, -0.1], np.float32)
    hi = np.array([0.01, 0.002, 0.01, 0.1], np.float32)  # dy never moved in the data
    plan = UnrolledPlan(policy, steps=2, lo=torch.from_numpy(lo), hi=torch.from_numpy(hi))
    x0 = torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        chunk, actions, *_ = plan(torch.rand(1, *INPUT_SHAPES["wrist"]), x0)
    np.testing.assert_allclose(
        actions.numpy(), minmax_unnormalize(chunk.numpy(), lo, hi), rtol=1e-6, atol=1e-9
    )
    assert np.all(actions.numpy()[..., 1] == lo[1])


def test_exported_graph_maps_a_companded_chunk_back(tmp_path: Path) -> None:
    """ModelConfig.action_power < 1: the graph ends with the inverse companding, as
    ``MitasPolicy.sample`` does (ONNX Runtime against torch, the same start noise)."""
    from dataclasses import replace

    from mitas_data.data.windows import WindowConfig
    from mitas_data.evaluation.onnx_export import export_policy
    from mitas_data.model import build_model, preset
    from mitas_data.sensors import INPUT_SHAPES
    from tests.model.conftest import perturb_zero_init

    policy = build_model(replace(preset("tiny", sensors="V"), action_power=0.5)).eval()
    perturb_zero_init(policy, seed=1)
    lo, hi = -np.ones(4, np.float32), np.ones(4, np.float32)
    meta = {"mitas.window": json.dumps(WindowConfig().to_dict())}
    path = tmp_path / "p.onnx"
    export_policy(policy, path, flow_steps=3, action_min=lo, action_max=hi, meta=meta)
    graph = OnnxPolicy(path)
    obs = {"wrist": np.random.default_rng(0).random((1, *INPUT_SHAPES["wrist"]), np.float32)}
    x0 = graph.noise(0)
    with torch.no_grad():
        want = policy.sample(
            {"wrist": torch.from_numpy(obs["wrist"])}, steps=3, noise=torch.from_numpy(x0)
        ).numpy()
        plain = build_model(replace(policy.config, action_power=1.0)).eval()
        plain.load_state_dict(policy.state_dict())
        raw = plain.sample(
            {"wrist": torch.from_numpy(obs["wrist"])}, steps=3, noise=torch.from_numpy(x0)
        ).numpy()
    np.testing.assert_allclose(graph.chunk(obs, x0), want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(want, np.sign(raw) * raw**2, atol=1e-5, rtol=0)
    assert np.abs(want - raw).max() > 1e-3  # the companding is not the identity here


def test_runs_and_exports_record_the_sim_task_revision(trained: tuple[Path, Path, Path]) -> None:
    """Every sim episode records its task's physics revision; a run keeps those of its training
    episodes, an export carries them, and a mismatch with the sim is put in words."""
    from mitas_data.episode import EpisodeReader
    from mitas_data.evaluation.closed_loop import revision_mismatch
    from mitas_data.sim.tasks.key_insertion import KeyInsertion

    eps, run, onnx_path = trained
    current = str(KeyInsertion.revision)
    for path in sorted(eps.glob("*.mcap")):
        with EpisodeReader(path) as ep:
            assert ep.info.extra["task_revision"] == current
    assert load_run(run).trained_revisions == {"key_insertion": [current]}
    assert OnnxPolicy(onnx_path, threads=1).trained_revisions == {"key_insertion": [current]}
    assert revision_mismatch({"key_insertion": [current]}, "key_insertion", int(current)) == ""
    assert revision_mismatch({"wiping": ["1"]}, "key_insertion", 2) == ""  # not trained on it
    older = revision_mismatch({"key_insertion": ["1", "2"]}, "key_insertion", 2)
    assert "revision 1, 2" in older and "at revision 2" in older
    assert "does not record" in revision_mismatch(None, "key_insertion", 2)
    assert revision_mismatch(None, "wiping", 1) == ""  # never revised: nothing to doubt
