from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest
import torch

from mitas_data.errors import ConfigError, DataError
from mitas_data.model import MitasPolicy, ModelConfig, build_model, preset
from mitas_data.sensors import parse_sensors

from .conftest import make_batch, perturb_zero_init
from .test_params import PAPER

SMALL_SPARSH: dict[str, Any] = {
    "dim": 32,
    "heads": 4,
    "depth": 2,
    "time_dim": 16,
    "time_hidden": 32,
    "sparsh_uni_depth": 1,
    "sparsh_fusion_depth": 2,
    "sparsh_mlp_hidden": 32,
    "sparsh_evetac_width": 8,
    "vit_depth": 1,
    "vit_mlp_hidden": 32,
}


@pytest.mark.parametrize(("model", "sensors", "cotrain"), [row[:3] for row in PAPER])
def test_full_size_shapes(model: str, sensors: str, cotrain: bool) -> None:
    policy = build_model(preset(model, sensors=sensors, cotrain=cotrain)).eval()
    batch = make_batch(1)
    with torch.no_grad():
        cond = policy.encode(batch)
    assert cond.shape == (1, policy.config.tokens_per_obs(), 256)
    actions = policy.sample(batch, steps=2, generator=torch.Generator().manual_seed(0))
    assert actions.shape == (1, 16, 4)


@pytest.mark.parametrize("sensors", ["V", "V+G", "V+E", "V+G+E"])
def test_tiny_every_sensor_subset(sensors: str) -> None:
    policy = build_model(preset("tiny", sensors=sensors))
    batch = make_batch(2)
    loss = policy.loss(batch, generator=torch.Generator().manual_seed(0))
    assert loss.shape == () and torch.isfinite(loss)
    actions = policy.sample(batch, steps=3)
    assert actions.shape == (2, 16, 4)
    assert policy.encode(batch).shape == (2, policy.config.tokens_per_obs(), 64)


@pytest.mark.parametrize("sensors", ["V", "V+G", "V+E", "V+G+E"])
def test_small_sparsh_sensor_subsets(sensors: str) -> None:
    cfg = ModelConfig(model="sparsh-x", sensors=parse_sensors(sensors), **SMALL_SPARSH)
    policy = build_model(cfg)
    batch = make_batch(2)
    assert torch.isfinite(policy.loss(batch))
    assert policy.encode(batch).shape == (2, policy.config.tokens_per_obs(), 32)
    assert policy.sample(batch, steps=2).shape == (2, 16, 4)


@pytest.mark.parametrize("sensors", ["G", "E", "G+E"])
def test_a_subset_without_the_wrist_camera_is_refused_as_by_the_data_layer(sensors: str) -> None:
    from mitas_data.errors import ConfigError

    with pytest.raises(ConfigError, match="wrist camera"):
        preset("tiny", sensors=sensors)
    with pytest.raises(ConfigError, match="wrist camera"):
        ModelConfig(sensors=tuple(parse_sensors("V+G+E")[1:]))


def test_only_configured_keys_are_required() -> None:
    policy = build_model(preset("tiny", sensors="V+G"))
    batch = make_batch(2)
    del batch["evetac"]
    policy.sample(batch, steps=1)
    del batch["gelsight"]
    with pytest.raises(DataError) as err:
        policy.sample(batch, steps=1)
    assert err.value.stream == "gelsight"
    with pytest.raises(ConfigError):
        policy.sample(make_batch(1), sensors=("evetac",))  # no Evetac branch


def test_loss_falls_when_overfitting_tiny_batch() -> None:
    torch.manual_seed(0)
    policy = build_model(preset("tiny", sensors="V+G+E"))
    batch = make_batch(2)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)

    def draw() -> torch.Generator:  # the same noise and flow times every step: a fixed tiny set
        return torch.Generator().manual_seed(123)

    def eval_loss() -> float:
        with torch.no_grad():
            return policy.loss(batch, generator=draw()).item()

    before = eval_loss()
    for _ in range(30):
        loss = policy.loss(batch, generator=draw())
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = eval_loss()
    assert after < 0.3 * before, (before, after)


def test_cached_path_equals_reference_full_size() -> None:
    policy = build_model(preset("mitas")).eval()
    perturb_zero_init(policy)
    batch = make_batch(1, seed=3)
    noise = torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(5))
    fast = policy.sample(batch, steps=10, noise=noise)
    ref = policy.sample(batch, steps=10, noise=noise, cached=False)
    assert (fast - ref).abs().max().item() < 1e-5
    assert (fast - noise).abs().max().item() > 1e-2  # the head does something


def _cotrain_check(policy: MitasPolicy) -> None:
    perturb_zero_init(policy, seed=1)
    dep = policy.deployed()
    assert "evetac" not in dep.encoder.sensors
    batch = make_batch(2, seed=2)
    no_e = {k: v for k, v in batch.items() if k != "evetac"}
    noise = torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(0))
    a = policy.sample(no_e, noise=noise, steps=3)
    b = dep.sample(no_e, noise=noise, steps=3)
    assert (a - b).abs().max().item() < 1e-5
    la = policy.loss(no_e, generator=torch.Generator().manual_seed(0), sensors=dep.config.sensors)
    lb = dep.loss(no_e, generator=torch.Generator().manual_seed(0))
    assert abs(la.item() - lb.item()) < 1e-5


def test_cotrained_mitas_without_evetac_equals_deployed() -> None:
    _cotrain_check(build_model(preset("mitas", sensors="V+G", cotrain=True)).eval())


def test_cotrained_sparsh_without_evetac_equals_deployed() -> None:
    cfg = ModelConfig(model="sparsh-x", sensors=("wrist", "gelsight"), cotrain=True, **SMALL_SPARSH)
    _cotrain_check(build_model(cfg).eval())


def test_cotrain_loss_drops_evetac_for_half_the_batch() -> None:
    policy = build_model(preset("tiny", sensors="V+G", cotrain=True))
    perturb_zero_init(policy, seed=4)
    b = 6
    batch = make_batch(b, seed=1)
    seed = 7
    # replicate the documented draw order: x0, t, then the permutation whose first half drops E
    g = torch.Generator().manual_seed(seed)
    torch.randn(b, 16, 4, generator=g)
    torch.rand(b, generator=g)
    order = torch.randperm(b, generator=g)
    dropped, kept = order[: b // 2], order[b // 2 :]
    base = policy.loss(batch, generator=torch.Generator().manual_seed(seed))
    changed = dict(batch)
    changed["evetac"] = batch["evetac"].clone()
    changed["evetac"][dropped] = torch.rand(b // 2, 1, 16, 120, 160) - 0.5
    same = policy.loss(changed, generator=torch.Generator().manual_seed(seed))
    assert torch.equal(base, same)  # dropped samples never see their Evetac input
    changed["evetac"][kept] = torch.rand(b - b // 2, 1, 16, 120, 160) - 0.5
    other = policy.loss(changed, generator=torch.Generator().manual_seed(seed))
    assert not torch.equal(base, other)  # the other half does
    other.backward()
    grad = dict(policy.encoder.named_parameters())["stems.evetac.proj.weight"].grad
    assert grad is not None and grad.abs().sum() > 0  # and the Evetac stem is trained


@pytest.mark.parametrize("name", ["mitas", "sparsh-x", "vit"])
def test_attention_weights_sum_to_one(name: str) -> None:
    if name == "mitas":
        policy = build_model(preset("tiny"))
    else:
        sensors = ("wrist",) if name == "vit" else ("wrist", "gelsight", "evetac")
        policy = build_model(ModelConfig(model=name, sensors=sensors, **SMALL_SPARSH))  # type: ignore[arg-type]
    perturb_zero_init(policy, seed=2)
    batch = make_batch(2)
    noise = torch.randn(2, 16, 4)
    actions, cap = policy.sample_with_attention(batch, steps=4, noise=noise, capture_steps="all")
    n = policy.config.tokens_per_obs()
    assert cap.weights.shape == (4, policy.config.depth, 2, policy.config.heads, 16, n)
    assert torch.allclose(cap.weights.sum(-1), torch.ones(()), atol=1e-5)
    assert len(cap.modality) == n and cap.steps == (0, 1, 2, 3)
    mass = sum(cap.per_modality().values())
    assert torch.allclose(mass, torch.ones(()), atol=1e-5)  # type: ignore[arg-type]
    assert (actions - policy.sample(batch, steps=4, noise=noise)).abs().max().item() < 1e-5
    _, last = policy.sample_with_attention(batch, steps=4, noise=noise)
    assert last.steps == (3,) and last.weights.shape[0] == 1


def test_loss_takes_explicit_noise_and_times() -> None:
    policy = build_model(preset("tiny", sensors="V+G"))
    perturb_zero_init(policy, seed=5)
    batch = make_batch(3, seed=4)
    g = torch.Generator().manual_seed(9)
    x0 = torch.randn(3, 16, 4, generator=g)
    t = torch.rand(3, generator=g)
    drawn = policy.loss(batch, generator=torch.Generator().manual_seed(9))
    given = policy.loss(batch, noise=x0, t=t)
    assert torch.equal(drawn, given)
    assert not torch.equal(given, policy.loss(batch, noise=x0, t=t.flip(0)))
    with pytest.raises(DataError):
        policy.loss(batch, noise=x0[:2], t=t)


def test_stem_centring_subtracts_the_running_mean_of_every_stem() -> None:
    """After one update, the centred stem outputs of the batch it saw average to zero, while the
    stems' own outputs do not; more updates move the mean by the configured momentum."""
    policy = build_model(preset("tiny", sensors="V+G"))
    enc = policy.encoder
    batch = make_batch(8)
    policy.train()
    policy.loss(batch, generator=torch.Generator().manual_seed(0))
    policy.update_statistics()
    policy.eval()
    with torch.no_grad():
        for s in ("wrist", "gelsight"):
            raw = enc.stems[s](batch[s])
            centred = enc._stem(batch, s)
            assert raw.mean(0).abs().max() > 1e-2
            assert centred.mean(0).abs().max() < 1e-5
    before = enc.centre_wrist.clone()
    other = make_batch(8, seed=1)
    policy.train()
    policy.loss(other, generator=torch.Generator().manual_seed(0))
    policy.update_statistics()
    with torch.no_grad():
        seen = enc.stems["wrist"](other["wrist"]).mean(0, keepdim=True)
    m = policy.config.centre_momentum
    torch.testing.assert_close(enc.centre_wrist, (1 - m) * before + m * seen, atol=1e-5, rtol=0)
    assert int(enc.centre_updates) == 2
    # the trainer paces the momentum by the learning-rate factor (here 0.25; 0 freezes it)
    before = enc.centre_wrist.clone()
    policy.loss(other, generator=torch.Generator().manual_seed(0))
    policy.update_statistics(rate=0.25)
    mm = 0.25 * m
    torch.testing.assert_close(enc.centre_wrist, (1 - mm) * before + mm * seen, atol=1e-5, rtol=0)
    policy.loss(batch, generator=torch.Generator().manual_seed(0))
    frozen = enc.centre_wrist.clone()
    policy.update_statistics(rate=0.0)
    assert torch.equal(enc.centre_wrist, frozen)


def test_centred_tokens_of_a_sample_do_not_depend_on_the_rest_of_the_batch() -> None:
    policy = build_model(preset("tiny", sensors="V+G"))
    batch = make_batch(4)
    policy.train()
    policy.loss(batch, generator=torch.Generator().manual_seed(0))
    policy.update_statistics()
    for mode in (True, False):
        policy.train(mode)
        with torch.no_grad():
            whole = policy.encode(batch)
            one = policy.encode({k: v[2:3] for k, v in batch.items()})
        torch.testing.assert_close(whole[2:3], one, atol=1e-5, rtol=1e-5)


def test_a_config_written_before_centring_builds_the_earlier_layout() -> None:
    data = preset("tiny").to_dict()
    del data["centre_stems"], data["centre_momentum"]
    old = ModelConfig.from_dict(data)
    assert not old.centre_stems
    assert not any(k.startswith("encoder.centre") for k in build_model(old).state_dict())
    assert any(k.startswith("encoder.centre") for k in build_model(preset("tiny")).state_dict())


def _prior_policy(**kw: Any) -> MitasPolicy:
    return build_model(replace(preset("tiny", sensors="V+G", **kw), mean_prior=True))


def test_mean_prior_chunk_is_the_prior_plus_the_integrated_residual() -> None:
    """sample = mu(C) + Euler-integrated residual: with the head's velocity still zero (its
    output layer starts at zero) the chunk is exactly the start noise plus the prior."""
    policy = _prior_policy().eval()
    batch = make_batch(3)
    noise = torch.randn(3, 16, 4, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        mu = policy.prior(policy.encode(batch), policy.config.sensors)  # type: ignore[misc]
        for cached in (True, False):
            chunk = policy.sample(batch, steps=3, noise=noise, cached=cached)
            torch.testing.assert_close(chunk, noise + mu, atol=1e-6, rtol=0)
    assert mu.abs().max() > 1e-3  # the prior is not zero at initialisation


def test_mean_prior_loss_is_residual_flow_plus_weighted_prior_mse() -> None:
    from mitas_data.model.flow import flow_pair, masked_mse

    policy = _prior_policy()
    perturb_zero_init(policy, seed=2)
    batch = make_batch(3, seed=4)
    g = torch.Generator().manual_seed(9)
    x0, t = torch.randn(3, 16, 4, generator=g), torch.rand(3, generator=g)
    x1, mask = batch["action"], batch.get("action_mask")
    with torch.no_grad():
        cond = policy.encode(batch)
        mu = policy.prior(cond, policy.config.sensors)  # type: ignore[misc]
        xt, u = flow_pair(x1 - mu, x0, t)
        want = masked_mse(policy.head(xt, t, cond), u, mask) + masked_mse(mu, x1, mask)
        got = policy.loss(batch, noise=x0, t=t)
    torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-6)


def test_mean_prior_learns_the_chunk_of_each_observation() -> None:
    """Two observations with different chunks: after a few steps the prior tells them apart."""
    torch.manual_seed(0)
    policy = _prior_policy()
    batch = make_batch(2, seed=3)
    batch["action"] = torch.stack([torch.full((16, 4), 0.5), torch.full((16, 4), -0.5)])
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    for step in range(40):
        loss = policy.loss(batch, generator=torch.Generator().manual_seed(step))
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    with torch.no_grad():
        mu = policy.prior(policy.encode(batch), policy.config.sensors)  # type: ignore[misc]
    real = batch["action_mask"]  # padded steps carry no target
    err = (mu - batch["action"]).abs()[real]
    assert err.mean() < 0.1 and err.max() < 0.3, mu.mean((1, 2))


def test_cotrained_mean_prior_policy_without_evetac_equals_deployed() -> None:
    policy = _prior_policy(cotrain=True).eval()
    perturb_zero_init(policy, seed=6)
    batch = make_batch(2)
    noise = torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        full = policy.sample(batch, steps=2, noise=noise, sensors=("wrist", "gelsight"))
        deployed = policy.deployed().eval().sample(batch, steps=2, noise=noise)
    torch.testing.assert_close(full, deployed, atol=1e-6, rtol=0)


def test_head_integrate_equals_the_reference_euler_loop() -> None:
    from mitas_data.model.flow import euler_integrate, euler_times

    policy = build_model(preset("tiny", sensors="V+G")).eval()
    perturb_zero_init(policy, seed=3)
    batch = make_batch(2)
    x0 = torch.randn(2, 16, 4, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        cond = policy.encode(batch)
        want = euler_integrate(lambda x, t, k: policy.head(x, t, cond), x0, 5)
        got = policy.head.integrate(x0, cond, euler_times(5))
    assert (want - x0).abs().max() > 1e-2  # the perturbed head moves the noise
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


def test_mean_prior_reads_where_on_the_grid_not_only_the_mean() -> None:
    from mitas_data.model.prior import MeanPrior

    torch.manual_seed(0)
    prior = MeanPrior(("wrist", "gelsight"), 8, 16, 4)
    n_w, n_g = 256, 192
    cond = torch.randn(1, n_w + n_g + 4, 8)
    moved = cond.clone()  # the GelSight grid's rows swapped top/bottom: same token mean
    grid = moved[:, n_w : n_w + n_g].reshape(1, 12, 16, 8)
    moved[:, n_w : n_w + n_g] = grid.flip(1).reshape(1, n_g, 8)
    extra = cond.clone()
    extra[:, -4:] = 0.0  # the extra tokens are not read
    with torch.no_grad():
        base = prior(cond, ("wrist", "gelsight"))
        assert (prior(moved, ("wrist", "gelsight")) - base).abs().max() > 1e-3
        torch.testing.assert_close(prior(extra, ("wrist", "gelsight")), base)
        # a sensor left out adds nothing: as if its tokens were all zero
        silent = cond.clone()
        silent[:, n_w : n_w + n_g] = 0.0
        wrist_only = prior(cond[:, :n_w], ("wrist",))
        torch.testing.assert_close(wrist_only, prior(silent, ("wrist", "gelsight")))


def test_cotrained_mean_prior_trains_the_evetac_readout_and_the_others() -> None:
    policy = _prior_policy(cotrain=True)
    loss = policy.loss(make_batch(4), generator=torch.Generator().manual_seed(0))
    loss.backward()
    assert policy.prior is not None
    for sensor in ("wrist", "gelsight", "evetac"):
        grad = policy.prior.readouts[sensor].weight.grad
        assert grad is not None and grad.abs().sum() > 0, sensor


def test_action_power_companding_round_trips_and_widens_small_actions() -> None:
    from mitas_data.model.flow import compand

    a = torch.linspace(-1, 1, 41)
    torch.testing.assert_close(compand(compand(a, 0.5), 2.0), a, atol=1e-6, rtol=0)
    assert torch.equal(compand(a, 1.0), a)
    # a small action takes more of [-1, 1]; the ends and the sign stay
    assert compand(torch.tensor([0.04, -0.04, 1.0]), 0.5).tolist() == pytest.approx([0.2, -0.2, 1])
    with pytest.raises(ConfigError, match="action_power"):
        replace(preset("tiny"), action_power=1.5)


def test_action_power_policy_models_the_companded_chunk() -> None:
    """With action_power 0.5 the loss is the power-1 policy's loss on the companded chunk (same
    weights), and a sample is the power-1 sample mapped back, in both sampling paths."""
    from mitas_data.model.flow import compand

    plain = _prior_policy()
    perturb_zero_init(plain, seed=5)
    sq = build_model(replace(plain.config, action_power=0.5))
    sq.load_state_dict(plain.state_dict())
    batch = make_batch(3, seed=6)
    g = torch.Generator().manual_seed(2)
    x0, t = torch.randn(3, 16, 4, generator=g), torch.rand(3, generator=g)
    with torch.no_grad():
        got = sq.loss(batch, noise=x0, t=t)
        want = plain.loss({**batch, "action": compand(batch["action"], 0.5)}, noise=x0, t=t)
        torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-6)
        assert not torch.allclose(got, plain.loss(batch, noise=x0, t=t))
        for cached in (True, False):
            s = sq.sample(batch, steps=3, noise=x0, cached=cached)
            p = plain.sample(batch, steps=3, noise=x0, cached=cached)
            torch.testing.assert_close(s, compand(p, 2.0), atol=1e-5, rtol=1e-5)


def test_grasp_readout_adds_its_weighted_mse_and_sampling_ignores_it() -> None:
    """loss = the policy's loss + grasp_weight * MSE(readout(mean token), grasp); without
    ``grasp`` in the batch the read-out is left out, and the chunk does not depend on it."""
    import torch.nn.functional as F

    cfg = replace(preset("tiny", sensors="V+G"), grasp_targets=("u", "yaw"), grasp_weight=0.5)
    policy = build_model(cfg)
    perturb_zero_init(policy, seed=3)
    plain = build_model(replace(cfg, grasp_targets=()))
    own = policy.state_dict()
    plain.load_state_dict({k: own[k] for k in plain.state_dict()}, strict=True)
    batch = make_batch(3, seed=5)
    grasp = torch.randn(3, 2, generator=torch.Generator().manual_seed(2))
    g = torch.Generator().manual_seed(9)
    x0, t = torch.randn(3, 16, 4, generator=g), torch.rand(3, generator=g)
    with torch.no_grad():
        base = plain.loss(batch, noise=x0, t=t)
        torch.testing.assert_close(policy.loss(batch, noise=x0, t=t), base)
        aux = F.mse_loss(policy.readout(policy.encode(batch).mean(1)), grasp)  # type: ignore[misc]
        got = policy.loss({**batch, "grasp": grasp}, noise=x0, t=t)
        torch.testing.assert_close(got, base + 0.5 * aux, atol=1e-6, rtol=1e-6)
        assert float(aux) > 1e-3
        noise = torch.randn(3, 16, 4, generator=torch.Generator().manual_seed(4))
        torch.testing.assert_close(
            policy.eval().sample(batch, steps=2, noise=noise),
            plain.eval().sample(batch, steps=2, noise=noise),
        )
    with pytest.raises(DataError, match="grasp has shape"):
        policy.loss({**batch, "grasp": grasp[:, :1]}, noise=x0, t=t)
    with pytest.raises(ConfigError, match="twice"):
        replace(cfg, grasp_targets=("u", "u"))


def test_grasp_readout_trains_the_encoder_to_keep_the_quantity() -> None:
    """A quantity only the GelSight image carries (its mean brightness): the read-out's error
    falls when the encoder and read-out train on it."""
    cfg = replace(preset("tiny", sensors="V+G"), grasp_targets=("bright",), grasp_weight=1.0)
    policy = build_model(cfg)
    batch = make_batch(8, seed=1)
    grasp = (batch["gelsight"].mean((1, 2, 3)) - batch["gelsight"].mean()).unsqueeze(1)
    grasp = grasp / grasp.std()
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)

    def readout_error() -> float:
        with torch.no_grad():
            pred = policy.readout(policy.encode(batch).mean(1))  # type: ignore[misc]
            return float(((pred - grasp) ** 2).mean())

    before = readout_error()
    for i in range(60):
        opt.zero_grad()
        policy.loss(
            {**batch, "grasp": grasp}, generator=torch.Generator().manual_seed(i)
        ).backward()
        opt.step()
        policy.update_statistics()
    assert readout_error() < 0.2 * before


def test_evetac_dropout_is_validated_and_labelled() -> None:
    with pytest.raises(ConfigError, match="deployed with Evetac"):
        replace(preset("tiny", sensors="V+G"), evetac_dropout=0.5)
    for bad in (-0.1, 1.0):
        with pytest.raises(ConfigError, match="evetac_dropout"):
            replace(preset("tiny"), evetac_dropout=bad)
    cfg = replace(preset("tiny"), evetac_dropout=0.25)
    assert cfg.label() == "mitas V+G+E E-dropout 0.25"
    assert cfg.model_sensors == ("wrist", "gelsight", "evetac")  # no extra branch: same weights


def test_evetac_dropout_loss_uses_the_v_g_path_of_the_same_weights() -> None:
    from mitas_data.model.policy import evetac_drop

    cfg = replace(preset("tiny"), evetac_dropout=0.5, mean_prior=True)
    policy = build_model(cfg)
    perturb_zero_init(policy, seed=6)
    b = 6
    batch = make_batch(b, seed=3)
    g = torch.Generator().manual_seed(2)
    x0, t = torch.randn(b, 16, 4, generator=g), torch.rand(b, generator=g)
    every = torch.ones(b, dtype=torch.bool)
    dropped = policy.loss(batch, noise=x0, t=t, drop_evetac=every)
    vg = policy.loss(batch, noise=x0, t=t, sensors=("wrist", "gelsight"))
    assert abs(dropped.item() - vg.item()) < 1e-6
    kept = policy.loss(batch, noise=x0, t=t, drop_evetac=~every)
    full = policy.loss(batch, noise=x0, t=t, sensors=cfg.sensors)
    assert abs(kept.item() - full.item()) < 1e-6 and abs(kept.item() - vg.item()) > 1e-6
    # a drawn split: the dropped samples never see their Evetac input, the others do
    drop = evetac_drop(b, cfg, generator=torch.Generator().manual_seed(0))
    assert 0 < int(drop.sum()) < b
    base = policy.loss(batch, noise=x0, t=t, drop_evetac=drop)
    changed = dict(batch)
    changed["evetac"] = batch["evetac"].clone()
    changed["evetac"][drop] = torch.rand(int(drop.sum()), 1, 16, 120, 160) - 0.5
    assert torch.equal(base, policy.loss(changed, noise=x0, t=t, drop_evetac=drop))
    changed["evetac"][~drop] = torch.rand(int((~drop).sum()), 1, 16, 120, 160) - 0.5
    assert not torch.equal(base, policy.loss(changed, noise=x0, t=t, drop_evetac=drop))
    rates = [
        float(evetac_drop(64, cfg, generator=torch.Generator().manual_seed(s)).float().mean())
        for s in range(40)
    ]
    assert 0.44 < sum(rates) / len(rates) < 0.56  # each sample with probability 0.5
    plain = preset("tiny")
    assert not evetac_drop(8, plain, generator=torch.Generator().manual_seed(0)).any()
