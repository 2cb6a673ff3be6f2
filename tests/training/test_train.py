"""Training runs: exact resume, safe checkpoints, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mitas_data.errors import CheckpointError, ConfigError, DataError, UsageError
from mitas_data.evaluation.runs import load_run
from mitas_data.training.checkpoint import (
    copy_for_inference,
    latest_checkpoint,
    load_checkpoint,
)
from mitas_data.training.config import TrainConfig
from mitas_data.training.loop import train
from tests.episode.conftest import write_synthetic


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("episodes")
    for i in range(3):
        write_synthetic(root / f"ep{i}.mcap", duration_s=2.0, seed=i)
    return root


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MITAS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


CFG = TrainConfig(
    steps=4, batch_size=4, val_every=2, checkpoint_every=2, val_fraction=0.34, warmup_steps=1
)


def losses(run: Path) -> list[float]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [r["loss"] for r in rows]


class StopError(Exception):
    pass


def stop_at(step: int):  # type: ignore[no-untyped-def]
    """An ``on_step`` callback that interrupts training after ``step``."""

    def stop(m) -> None:  # type: ignore[no-untyped-def]
        if m.step == step:
            raise StopError

    return stop


def test_resume_equals_uninterrupted(tmp_path: Path, data: Path) -> None:
    whole = train([data], tmp_path / "whole", CFG)

    with pytest.raises(StopError):
        train([data], tmp_path / "cut", CFG, on_step=stop_at(2))
    assert load_checkpoint(tmp_path / "cut").step == 2
    resumed = train([data], tmp_path / "cut", CFG, resume=True)
    assert losses(tmp_path / "cut") == losses(tmp_path / "whole")
    a = load_checkpoint(whole.checkpoint).model
    b = load_checkpoint(resumed.checkpoint).model
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_past_the_last_checkpoint_keeps_one_record_per_step(
    tmp_path: Path, data: Path
) -> None:
    """Interrupted after step 3, with the last checkpoint at step 2: the resumed run runs step 3
    again, and metrics.jsonl holds each step once, as the uninterrupted run's."""
    train([data], tmp_path / "whole", CFG)

    with pytest.raises(StopError):
        train([data], tmp_path / "cut", CFG, on_step=stop_at(3))
    assert load_checkpoint(tmp_path / "cut").step == 2
    assert len(losses(tmp_path / "cut")) == 3  # step 3 was logged before the interruption
    train([data], tmp_path / "cut", CFG, resume=True)
    steps = [json.loads(ln)["step"] for ln in (tmp_path / "cut" / "metrics.jsonl").open()]
    assert steps == [1, 2, 3, 4]
    assert losses(tmp_path / "cut") == losses(tmp_path / "whole")


def test_checkpoint_holds_config_stats_and_fingerprint(tmp_path: Path, data: Path) -> None:
    r = train([data], tmp_path / "run", CFG)
    ck = load_checkpoint(tmp_path / "run")
    assert ck.step == 4 and ck.path == r.checkpoint
    assert ck.meta["sensors"] == ["wrist", "gelsight", "evetac"]
    assert set(ck.meta["stats"]["action"]) == {"min", "max", "mean", "std"}
    assert len(ck.meta["data"]["fingerprint"]) == 20
    assert json.loads((tmp_path / "run" / "config.json").read_text())["steps"] == 4


def test_run_folder_is_never_clobbered(tmp_path: Path, data: Path) -> None:
    train([data], tmp_path / "run", CFG)
    with pytest.raises(UsageError, match="already holds a run"):
        train([data], tmp_path / "run", CFG)
    with pytest.raises(UsageError, match="other options"):
        train(
            [data],
            tmp_path / "run",
            TrainConfig(**{**CFG.to_dict(), "steps": 5, "betas": (0.95, 0.999)}),
            resume=True,
        )
    with pytest.raises(UsageError, match="nothing to resume"):
        train([data], tmp_path / "fresh", CFG, resume=True)


def test_interrupted_save_leaves_previous_checkpoint(tmp_path: Path, data: Path) -> None:
    train([data], tmp_path / "run", CFG)
    root = tmp_path / "run" / "checkpoints"
    good = latest_checkpoint(tmp_path / "run")
    half = root / ".step_00000006.tmp"  # what a kill during the next save leaves
    half.mkdir()
    (half / "model.safetensors").write_bytes(b"\x00" * 10)
    assert latest_checkpoint(tmp_path / "run") == good
    assert load_checkpoint(tmp_path / "run").step == 4


def test_inference_copy_loads_without_optimiser_and_cannot_resume(
    tmp_path: Path, data: Path
) -> None:
    train([data], tmp_path / "run", CFG)
    ck = copy_for_inference(tmp_path / "run", tmp_path / "slim", extra=("metrics.jsonl",))
    assert sorted(p.name for p in ck.iterdir()) == ["meta.json", "model.safetensors"]
    assert (tmp_path / "slim" / "metrics.jsonl").exists()
    meta = json.loads((ck / "meta.json").read_text())
    assert all("/" not in p for p in meta["data"]["episodes"])  # no local paths
    full, slim = load_run(tmp_path / "run"), load_run(tmp_path / "slim")
    a, b = full.policy.state_dict(), slim.policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(CheckpointError, match=r"lacks optimizer\.safetensors"):
        load_checkpoint(tmp_path / "slim")
    with pytest.raises(CheckpointError, match="destination exists"):
        copy_for_inference(tmp_path / "run", tmp_path / "slim")


def test_corrupt_and_foreign_checkpoints_are_refused(tmp_path: Path, data: Path) -> None:
    train([data], tmp_path / "run", CFG)
    ck = latest_checkpoint(tmp_path / "run")
    assert ck is not None
    (ck / "model.safetensors").write_bytes(b"\x80\x04 not safetensors")  # a pickle header
    with pytest.raises(CheckpointError, match=r"corrupt model\.safetensors"):
        load_checkpoint(ck)
    (ck / "meta.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(CheckpointError, match="foreign"):
        load_checkpoint(ck)
    (ck / "meta.json").write_text("{not json")
    with pytest.raises(CheckpointError, match=r"corrupt meta\.json"):
        load_checkpoint(ck)


def test_resume_with_another_sensor_set_is_refused(tmp_path: Path, data: Path) -> None:
    train([data], tmp_path / "run", CFG)
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    cfg["sensors"] = "V+G"
    (tmp_path / "run" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="mitas V\\+G\\+E"):
        train([data], tmp_path / "run", TrainConfig.from_dict(cfg), resume=True)


def test_bad_options_name_the_field() -> None:
    with pytest.raises(ConfigError, match="batch_size"):
        TrainConfig(batch_size=0)
    with pytest.raises(ConfigError, match="unknown training option"):
        TrainConfig.from_dict({"stepz": 3})


def test_optimiser_groups_follow_the_paper() -> None:
    from mitas_data.model import build_model
    from mitas_data.training.loop import lr_factor, make_optimizer

    cfg = TrainConfig()  # paper recipe defaults
    policy = build_model(cfg.model_config())
    opt = make_optimizer(policy, cfg)
    enc, head = opt.param_groups
    assert (enc["name"], enc["lr"], head["name"], head["lr"]) == ("encoder", 1e-5, "head", 1e-4)
    assert enc["betas"] == head["betas"] == (0.95, 0.999)
    assert enc["weight_decay"] == head["weight_decay"] == 1e-6
    n_enc = sum(p.numel() for p in enc["params"])
    n_head = sum(p.numel() for p in head["params"])
    assert (n_enc, n_head) == (
        policy.count_parameters()["perception"],
        policy.count_parameters()["head"],
    )
    assert cfg.grad_clip == 1.0 and cfg.batch_size == 64
    # warm-up then cosine to zero
    assert lr_factor(0, steps=100, warmup=10) == pytest.approx(0.1)
    assert lr_factor(10, steps=100, warmup=10) == pytest.approx(1.0)
    assert lr_factor(55, steps=100, warmup=10) == pytest.approx(0.5)
    assert lr_factor(100, steps=100, warmup=10) == pytest.approx(0.0)


def test_offline_eval_writes_json(tmp_path: Path, data: Path) -> None:
    from mitas_data.evaluation.offline import evaluate_offline

    train([data], tmp_path / "run", CFG)
    out = tmp_path / "run" / "eval.json"
    m = evaluate_offline(tmp_path / "run", [data], out=out, batch_size=16)
    saved = json.loads(out.read_text())
    assert saved["windows"] == m.windows > 0 and saved["episodes"] == 3
    assert set(saved["mse_normalised"]) == {"dx", "dy", "dz", "dyaw"}
    assert saved["per_task"]["synthetic"]["windows"] == m.windows
    # physical MSE = normalised MSE scaled by ((max - min) / 2)² per dimension
    stats = load_checkpoint(tmp_path / "run").meta["stats"]["action"]
    for i, d in enumerate(("dx", "dy", "dz", "dyaw")):
        half = (stats["max"][i] - stats["min"][i]) / 2
        assert saved["mse_physical"][d] == pytest.approx(
            saved["mse_normalised"][d] * half**2, rel=1e-3
        )
    # the noise is seeded per window: another batch size gives the same figures
    other = evaluate_offline(tmp_path / "run", [data], batch_size=5)
    assert other.normalised == pytest.approx(m.normalised, rel=1e-5)
    assert evaluate_offline(tmp_path / "run", [data], batch_size=5, seed=1).normalised != (
        pytest.approx(m.normalised, rel=1e-5)
    )


def test_observation_history_is_refused_until_a_model_takes_it() -> None:
    with pytest.raises(ConfigError, match="n_obs"):
        TrainConfig(window={"n_obs": 4})
    assert TrainConfig(window={"n_obs": 1}).window_config().n_obs == 1


def test_cotraining_through_train_reaches_both_branches(tmp_path: Path, data: Path) -> None:
    from mitas_data.evaluation.runs import load_run
    from mitas_data.model import build_model

    cfg = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "sensors": "V+G", "cotrain": True})
    result = train([data], tmp_path / "cot", cfg)
    weights = load_checkpoint(result.checkpoint).model
    torch.manual_seed(cfg.seed)
    init = build_model(cfg.model_config()).state_dict()
    evetac = [k for k in weights if "evetac" in k]
    assert evetac and all(k in init for k in evetac)
    assert sum(not torch.equal(weights[k], init[k]) for k in evetac) > len(evetac) // 2
    loaded = load_run(tmp_path / "cot")  # deployed V+G, no Evetac branch
    assert loaded.sensors == ("wrist", "gelsight")
    assert not [k for k in loaded.policy.state_dict() if "evetac" in k]


def test_evetac_dropout_through_train_deploys_every_sensor(tmp_path: Path, data: Path) -> None:
    from mitas_data.model.policy import evetac_drop
    from mitas_data.training.distributed import Dist
    from mitas_data.training.objective import _SALT_COTRAIN, policy_loss
    from mitas_data.training.sampling import step_generator
    from tests.model.conftest import make_batch, perturb_zero_init

    opts = {"model_options": {"evetac_dropout": 0.5}}
    cfg = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, **opts})
    train([data], tmp_path / "drop", cfg)
    loaded = load_run(tmp_path / "drop")  # deployed with Evetac: the same weights, no copy
    assert loaded.sensors == ("wrist", "gelsight", "evetac")
    assert loaded.policy.config.label() == "mitas V+G+E E-dropout 0.5"
    # the objective drops Evetac for the samples of its (seed, step) split, and only those
    policy = loaded.policy.train()
    perturb_zero_init(policy, seed=3)  # 4 steps leave the zero-initialised gates near zero

    def split(step: int) -> torch.Tensor:
        return evetac_drop(4, policy.config, generator=step_generator(0, step, _SALT_COTRAIN))

    step = next(s for s in range(50) if 0 < int(split(s).sum()) < 4)
    drop, batch = split(step), make_batch(cfg.batch_size, seed=5)
    with torch.no_grad():
        base = policy_loss(policy, batch, cfg, step, Dist())
        changed = dict(batch)
        changed["evetac"] = batch["evetac"].clone()
        changed["evetac"][drop] = -batch["evetac"][drop]
        assert torch.equal(base, policy_loss(policy, changed, cfg, step, Dist()))
        changed["evetac"][~drop] = -batch["evetac"][~drop]
        assert not torch.equal(base, policy_loss(policy, changed, cfg, step, Dist()))


def test_cotraining_split_is_half_even_for_a_batch_of_one() -> None:
    from mitas_data.model.policy import cotrain_split
    from mitas_data.training.sampling import step_generator

    for b in (2, 7, 64):
        drops = [int(cotrain_split(b, generator=step_generator(0, s, 1)).sum()) for s in range(20)]
        assert set(drops) <= {b // 2, b // 2 + b % 2}
    ones = [bool(cotrain_split(1, generator=step_generator(0, s, 1))) for s in range(400)]
    assert 0.43 < sum(ones) / len(ones) < 0.57  # Evetac in about half of the steps


def test_closed_loop_rollouts_are_valid_episodes(tmp_path: Path, data: Path) -> None:
    from mitas_data.episode import EpisodeReader
    from mitas_data.episode.validate import validate_episode
    from mitas_data.evaluation.closed_loop import evaluate_sim

    train([data], tmp_path / "run", CFG)
    with pytest.warns(UserWarning, match="never trained on.*trained on synthetic"):
        res = evaluate_sim(tmp_path / "run", episodes=2, out=tmp_path / "sim", max_steps=12, seed=3)
    assert res.episodes == 2 and res.successes == 0  # an untrained policy does not insert a key
    lo, hi = res.ci95
    assert lo == 0.0 and 0.6 < hi < 0.7  # Wilson interval of 0/2
    saved = json.loads((tmp_path / "sim" / "eval_sim.json").read_text())
    assert saved["successes"] == 0 and len(saved["rollouts"]) == 2
    for row in saved["rollouts"]:  # task metrics as JSON numbers, not the metadata's text
        assert isinstance(row["max_depth_mm"], float) and isinstance(row["steps"], int), row
    for r in res.rollouts:
        assert validate_episode(r.path) == []
        with EpisodeReader(r.path) as ep:
            assert ep.info.operator == "policy:run"
            assert ep.streams["action"].count == r.steps == 12
            assert ep.success is False


def test_resume_with_other_data_is_refused(tmp_path: Path, data: Path) -> None:
    with pytest.raises(StopError):
        train([data], tmp_path / "run", CFG, on_step=stop_at(2))
    other = tmp_path / "other"
    for i in range(3):
        write_synthetic(other / f"ep{i}.mcap", duration_s=2.0, seed=10 + i)
    with pytest.raises(UsageError, match="other data"):
        train([other], tmp_path / "run", CFG, resume=True)
    assert load_checkpoint(tmp_path / "run").step == 2  # nothing overwritten


def test_tensorboard_events_when_installed(tmp_path: Path, data: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train([data], tmp_path / "run", CFG)
    acc = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("train/loss")] == [1, 2, 3, 4]
    assert [e.step for e in acc.Scalars("train/val_loss")] == [2, 4]
    jsonl = [
        json.loads(x)["loss"] for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()
    ]
    assert [e.value for e in acc.Scalars("train/loss")] == pytest.approx(jsonl, rel=1e-6)


def test_whole_batch_loader_gives_the_per_item_loss(data: Path) -> None:
    """train() is fed whole compact batches (one WindowDataset.batch fill per step, integer
    sensor arrays made float by to_model_inputs); the loss on the first step's batch equals the
    loss on default_collate of the same float items."""
    from mitas_data.data.dataset import to_model_inputs
    from mitas_data.model import build_model
    from mitas_data.training.distributed import Dist
    from mitas_data.training.loop import _batches, open_datasets
    from mitas_data.training.objective import policy_loss
    from mitas_data.training.sampling import StepBatchSampler

    cfg = TrainConfig(steps=2, batch_size=5, val_fraction=0.0, sensors="V+G+E")
    ds, _ = open_datasets([data], cfg)
    env = Dist()
    compact = next(iter(_batches(ds, cfg, 0, env)))
    assert compact["wrist"].dtype == torch.uint8 and compact["evetac"].dtype == torch.int8
    whole = to_model_inputs(compact, ds.config)
    idx = next(iter(StepBatchSampler(n=len(ds), batch_size=5, seed=cfg.seed, start=0, steps=2)))
    items = torch.utils.data.default_collate([ds[i] for i in idx])
    assert whole.keys() == items.keys()
    for k in whole:
        assert torch.equal(whole[k], items[k]), k
    torch.manual_seed(0)
    model = build_model(cfg.model_config())
    with torch.no_grad():
        a = policy_loss(model, whole, cfg, 0, env)
        b = policy_loss(model, items, cfg, 0, env)
    assert torch.equal(a, b) and torch.isfinite(a)


def test_model_options_reach_the_trained_and_reloaded_model(tmp_path: Path, data: Path) -> None:
    cfg = TrainConfig(
        **{
            **CFG.to_dict(),
            "betas": CFG.betas,
            "sensors": "V+G",
            "steps": 2,
            "model_options": {"mean_prior": True, "prior_weight": 0.5},
        }
    )
    assert cfg.model_config().mean_prior and cfg.model_config().prior_weight == 0.5
    train([data], tmp_path / "prior", cfg)
    loaded = load_run(tmp_path / "prior")
    assert loaded.policy.prior is not None and loaded.policy.config.prior_weight == 0.5
    with pytest.raises(ConfigError, match="prior_wieght"):
        TrainConfig(model_options={"prior_wieght": 1.0})
    with pytest.raises(ConfigError, match="sensors"):
        TrainConfig(model_options={"sensors": ["wrist"]})


def test_the_centres_move_at_the_pace_of_the_learning_rate(tmp_path: Path, data: Path) -> None:
    """centre_with_lr (default) scales the centres' momentum by the learning-rate factor, which
    the cosine decay brings below 1 in CFG's last steps: the centres end elsewhere than with a
    constant momentum, from the same seed and batches."""
    paced = load_checkpoint(train([data], tmp_path / "paced", CFG).checkpoint).model
    const_cfg = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "centre_with_lr": False})
    const = load_checkpoint(train([data], tmp_path / "const", const_cfg).checkpoint).model
    centres = [
        k for k in paced if k.startswith("encoder.centre_") and k != "encoder.centre_updates"
    ]
    assert centres
    assert all(int(m["encoder.centre_updates"]) == CFG.steps for m in (paced, const))
    assert any(not torch.allclose(paced[k], const[k], atol=1e-6) for k in centres)


def test_grasp_readout_in_training_and_its_refusal_on_real_data(
    tmp_path: Path, data: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """With grasp_weight 0 the read-out changes nothing (the same losses as a plain run); with
    a weight its MSE adds to the first loss and the run reloads with it; episodes without the
    privileged pose (real or converted) are refused before the run folder is written."""
    from mitas_data.sim import record_sim

    eps = tmp_path_factory.mktemp("sim") / "eps"
    record_sim(eps, task="key_insertion", episodes=3, seed=5)
    cfg = TrainConfig(
        sensors="V+G", steps=3, batch_size=4, val_every=3, val_fraction=0.34, warmup_steps=1
    )
    targets = ["in_hand_u_mm", "in_hand_v_mm", "in_hand_yaw_deg"]

    def run(name: str, **opts: object) -> Path:
        c = TrainConfig.from_dict({**cfg.to_dict(), "model_options": opts})
        train([eps], tmp_path / name, c)
        return tmp_path / name

    plain = run("plain")
    off = run("off", grasp_targets=targets, grasp_weight=0.0)
    on = run("on", grasp_targets=targets, grasp_weight=1.0)
    assert losses(off) == losses(plain)
    assert losses(on)[0] > losses(plain)[0]
    a, b = load_checkpoint(plain).model, load_checkpoint(on).model
    assert "readout.weight" in b and "readout.weight" not in a
    assert load_run(on).policy.config.grasp_targets == tuple(targets)
    with pytest.raises(DataError, match="in_hand_u_mm") as err:
        c = TrainConfig.from_dict({**CFG.to_dict(), "model_options": {"grasp_targets": targets}})
        train([data], tmp_path / "real", c)
    assert err.value.path is not None and err.value.path.parent == data
    assert not (tmp_path / "real").exists()


def test_event_augmentation_drops_adds_and_is_a_pure_function_of_the_draw() -> None:
    from mitas_data.functional.events import DEFAULT_EVENT_SCALE
    from mitas_data.training.objective import augment_events

    S = torch.tensor(DEFAULT_EVENT_SCALE).item()  # one event, as float32

    x = torch.zeros(3, 1, 16, 30, 40)
    x[:, :, :, 5:15, 5:25] = S  # 3,200 ON events per sample
    x[:, :, 8:, 20:25, 10:30] = -S  # 800 OFF events
    before = x.clone()
    y = augment_events(x, 7, 11, range(3), drop=0.25, noise=0.01, scale=DEFAULT_EVENT_SCALE)
    assert torch.equal(x, before)  # a new tensor; the cached batch is not touched
    assert set(y.unique().tolist()) <= {-S, 0.0, S}
    ev = x != 0
    kept = (y[ev] == x[ev]).float().mean().item()
    assert abs(kept - 0.75) < 0.03  # 12,000 events, binomial sd 0.004
    added = y[~ev] != 0
    expected = 0.01 * int((~ev).sum())  # places drawn over all elements; those on events skip
    assert abs(int(added.sum()) - expected) < 5 * expected**0.5
    on = (y[~ev] > 0).sum() / added.sum()
    assert 0.55 < float(on) < 0.65
    # sample i's draws depend only on (seed, step, position i): a DDP shard draws the same
    assert torch.equal(augment_events(x[1:], 7, 11, range(1, 3), drop=0.25, noise=0.01), y[1:])
    assert not torch.equal(augment_events(x, 7, 12, range(3), drop=0.25, noise=0.01), y)
    assert torch.equal(augment_events(x, 7, 11, range(3), drop=0.0, noise=0.0), x)


def test_event_augmentation_changes_only_the_training_loss_of_evetac_models() -> None:
    from mitas_data.model import build_model
    from mitas_data.training.distributed import Dist
    from mitas_data.training.objective import policy_loss
    from tests.model.conftest import make_batch, perturb_zero_init

    for sensors in ("V+G+E", "V+G"):
        cfg = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "sensors": sensors})
        aug = TrainConfig(**{**cfg.to_dict(), "betas": cfg.betas, "event_drop": 0.5})
        torch.manual_seed(0)
        policy = build_model(cfg.model_config()).train()
        perturb_zero_init(policy, seed=3)
        batch = make_batch(cfg.batch_size, seed=5)
        if sensors == "V+G":
            batch = {k: v for k, v in batch.items() if k != "evetac"}
        with torch.no_grad():
            plain = policy_loss(policy, batch, cfg, 1, Dist())
            augmented = policy_loss(policy, batch, aug, 1, Dist())
        assert torch.equal(plain, augmented) == (sensors == "V+G"), sensors
    with pytest.raises(ConfigError, match="event_noise"):
        TrainConfig(event_noise=1.0)


def test_warm_start_copies_the_weights_that_fit_and_records_them(
    tmp_path: Path, data: Path
) -> None:
    """V+G+E from a trained V+G: every V+G tensor is copied, Evetac's branch keeps its fresh
    initialisation, and the checkpoint records the source's weights (kept on resume)."""
    from mitas_data.model import build_model
    from mitas_data.training.warm import load_source, warm_start

    prior = {"model_options": {"mean_prior": True}}
    vg_cfg = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "sensors": "V+G", **prior})
    vg = load_checkpoint(train([data], tmp_path / "vg", vg_cfg).checkpoint)
    cfg = TrainConfig(
        **{**CFG.to_dict(), "betas": CFG.betas, "init_from": str(tmp_path / "vg"), **prior}
    )
    torch.manual_seed(0)
    fresh = build_model(cfg.model_config())
    before = {k: v.clone() for k, v in fresh.state_dict().items()}
    info = warm_start(fresh, load_source(tmp_path / "vg", model_kind="mitas"))
    after = fresh.state_dict()
    assert set(info["copied"]) == set(vg.model)
    assert all(torch.equal(after[k], vg.model[k]) for k in info["copied"])
    assert info["fresh"] and all("evetac" in k for k in info["fresh"])
    # the fresh branch starts silent: its mean-prior readout at zero, the rest as initialised
    silent = [k for k in info["fresh"] if k.startswith("prior.readouts.")]
    assert silent and all(not after[k].any() and before[k].any() for k in silent)
    assert all(torch.equal(after[k], before[k]) for k in set(info["fresh"]) - set(silent))
    assert not info["mismatched"]

    with pytest.raises(StopError):
        train([data], tmp_path / "warm", cfg, on_step=stop_at(2))
    train([data], tmp_path / "warm", cfg, resume=True)
    meta = load_checkpoint(tmp_path / "warm").meta
    assert meta["init_from"]["step"] == CFG.steps and len(meta["init_from"]["weights"]) == 64
    assert meta["train_config"]["init_from"] == str(tmp_path / "vg")


def test_a_warm_start_keeps_the_copied_stem_centres_and_starts_the_fresh_one(
    tmp_path: Path, data: Path
) -> None:
    """The first update after a warm start moves the copied centres (wrist, GelSight) at the
    running-mean pace, as the source's training would have, and sets the fresh stem's centre
    (Evetac) to its batch mean; a frozen warm start holds the copied centres. (Resetting the
    copied centres took away the offset the copied stems were trained with.)"""
    from mitas_data.model import build_model
    from mitas_data.training.warm import freeze, load_source, warm_start
    from tests.model.conftest import make_batch

    vg_cfg = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "sensors": "V+G"})
    train([data], tmp_path / "vg", vg_cfg)
    cfg = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "init_from": str(tmp_path / "vg")})
    batch = make_batch(4, seed=2)
    for frozen in (False, True):
        policy = build_model(cfg.model_config())
        info = warm_start(policy, load_source(tmp_path / "vg", model_kind="mitas"))
        if frozen:
            freeze(policy, info["copied"])
        enc = policy.encoder
        before = {s: getattr(enc, f"centre_{s}").clone() for s in enc.sensors}
        policy.train()
        policy.loss(batch, generator=torch.Generator().manual_seed(0))
        policy.update_statistics()
        m = policy.config.centre_momentum
        with torch.no_grad():
            for s in enc.sensors:
                seen = enc.stems[s](batch[s]).mean(0, keepdim=True)
                old = before[s]
                if s == "evetac":
                    want = seen
                else:
                    want = old if frozen else (1 - m) * old + m * seen
                    assert (seen - old).abs().max() > 1e-3  # the two rules differ here
                got = getattr(enc, f"centre_{s}")
                torch.testing.assert_close(got, want, atol=1e-5, rtol=0, msg=f"{s} {frozen}")


def test_warm_start_from_nothing_or_another_architecture_is_refused_before_writing(
    tmp_path: Path, data: Path
) -> None:
    base = {**CFG.to_dict(), "betas": CFG.betas}
    with pytest.raises(UsageError, match="no such run"):
        train([data], tmp_path / "a", TrainConfig(**{**base, "init_from": str(tmp_path / "x")}))
    assert not (tmp_path / "a").exists()
    src = train([data], tmp_path / "src", TrainConfig(**{**base, "steps": 2})).checkpoint
    meta = json.loads((src / "meta.json").read_text())
    meta["model_config"]["model"] = "vit"
    (src / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="'vit' checkpoint into a 'mitas' model"):
        train([data], tmp_path / "b", TrainConfig(**{**base, "init_from": str(tmp_path / "src")}))
    assert not (tmp_path / "b").exists()


def test_a_run_saved_before_an_option_existed_resumes(tmp_path: Path, data: Path) -> None:
    """A config.json without an option added since (here ``init_from``) reads as its default:
    --resume continues, and another value of a saved option is still refused."""
    with pytest.raises(StopError):
        train([data], tmp_path / "old", CFG, on_step=stop_at(2))
    path = tmp_path / "old" / "config.json"
    saved = json.loads(path.read_text())
    del saved["init_from"]
    path.write_text(json.dumps(saved))
    assert train([data], tmp_path / "old", CFG, resume=True).steps == CFG.steps
    other = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "steps": 6})
    with pytest.raises(UsageError, match=r"other options than the run's \(steps\)"):
        train([data], tmp_path / "old", other, resume=True)


def test_a_frozen_warm_start_trains_only_the_fresh_weights(tmp_path: Path, data: Path) -> None:
    from mitas_data.model import build_model

    base = {**CFG.to_dict(), "betas": CFG.betas}
    vg_run = train([data], tmp_path / "vg", TrainConfig(**{**base, "sensors": "V+G"}))
    vg = load_checkpoint(vg_run.checkpoint).model
    cfg = TrainConfig(**{**base, "init_from": str(tmp_path / "vg"), "freeze_copied": True})
    with pytest.raises(StopError):
        train([data], tmp_path / "warm", cfg, on_step=stop_at(2))
    train([data], tmp_path / "warm", cfg, resume=True)  # the resumed steps keep them frozen
    ck = load_checkpoint(tmp_path / "warm")
    torch.manual_seed(CFG.seed)  # the run's initialisation, as the loop draws it
    init = build_model(cfg.model_config())
    params = {n for n, _ in init.named_parameters()}
    copied = [k for k in ck.meta["init_from"]["copied"] if k in params]
    fresh = [k for k in ck.meta["init_from"]["fresh"] if k in params]
    assert ck.meta["init_from"]["frozen"] == len(copied) > 0
    assert all(torch.equal(ck.model[k], vg[k]) for k in copied)
    assert fresh and all("evetac" in k for k in fresh)
    assert any(not torch.equal(ck.model[k], init.state_dict()[k]) for k in fresh)
    free = TrainConfig(**{**base, "init_from": str(tmp_path / "vg")})
    unfrozen = load_checkpoint(train([data], tmp_path / "all", free).checkpoint).model
    assert any(not torch.equal(unfrozen[k], vg[k]) for k in copied)
    with pytest.raises(ConfigError, match="init_from"):
        TrainConfig(freeze_copied=True)
