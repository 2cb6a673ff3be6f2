"""Training runs: the paper's recipe as a library function (``mitas train`` wraps it).

Recipe (paper, "Training details"): Adam with betas (0.95, 0.999) and weight decay 1e-6, learning
rate 1e-4 for the policy head and 1e-5 for the perception encoder, cosine decay after a linear
warm-up, gradient-norm clipping at 1.0, batch 64. Validation loss on held-out episodes every
``val_every`` steps. Everything random is a function of ``(seed, step)`` (see
:mod:`mitas_data.sampling`), so ``resume`` continues exactly, and under ``torchrun`` each rank
reads its shard of the same global batches (DDP, gloo on CPU, nccl on GPU).

A run folder holds ``config.json`` (the resolved configuration), ``metrics.jsonl`` (one JSON
object per step and per validation), ``stats.json`` (normalisation statistics) and
``checkpoints/`` (:mod:`mitas_data.checkpoint`), and ``tensorboard/`` when the tensorboard package
is installed.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from .checkpoint import (
    latest_checkpoint,
    load_checkpoint,
    optimizer_from_tensors,
    optimizer_to_tensors,
    save_checkpoint,
)
from .errors import CheckpointError, ConfigError, UsageError
from .model import MODEL_KINDS, MitasPolicy, ModelConfig, build_model, preset
from .sampling import StepBatchSampler
from .stats import NormStats
from .windows import WindowConfig

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
STATS_FILE = "stats.json"


@dataclass(frozen=True, kw_only=True, slots=True)
class TrainConfig:
    """Every option of a training run (also the keys of ``--config FILE.toml``)."""

    model: str = "mitas"  # mitas | sparsh-x | vit | vit-cnn
    preset: str = "tiny"  # tiny (CPU-sized widths) | paper (the paper's sizes)
    sensors: str = "V+G+E"  # deployed sensor subset: V, V+G, V+E, V+G+E
    cotrain: bool = False  # train with Evetac on half of each batch, deploy without it
    steps: int = 2000  # optimiser steps
    batch_size: int = 64  # global batch (split across DDP ranks)
    lr_policy: float = 1e-4  # DiT head learning rate
    lr_encoder: float = 1e-5  # perception encoder learning rate
    betas: tuple[float, float] = (0.95, 0.999)  # Adam betas
    weight_decay: float = 1e-6  # Adam (L2) weight decay
    grad_clip: float = 1.0  # max global gradient norm
    warmup_steps: int = 50  # linear warm-up before the cosine decay
    val_fraction: float = 0.1  # share of episodes held out for validation
    val_every: int = 200  # steps between validation losses (0: only at the end)
    val_batches: int = 4  # batches per validation
    checkpoint_every: int = 500  # steps between checkpoints (always one at the end)
    keep_checkpoints: int = 3  # newest checkpoints kept
    num_workers: int = 0  # DataLoader worker processes
    seed: int = 0  # seeds the split, the batch order, noise and initialisation
    window: dict[str, Any] = field(default_factory=dict)  # WindowConfig overrides

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "val_batches"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=name)
        for name in ("lr_policy", "lr_encoder", "grad_clip"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(f"must be > 0, got {getattr(self, name)}", field=name)
        if not 0 <= self.val_fraction < 1:
            raise ConfigError(f"must be in [0, 1), got {self.val_fraction}", field="val_fraction")
        if self.model not in MODEL_KINDS:
            raise ConfigError(
                f"unknown model {self.model!r}; one of {', '.join(MODEL_KINDS)}", field="model"
            )
        if self.preset not in ("tiny", "paper"):
            raise ConfigError(f"must be 'tiny' or 'paper', got {self.preset!r}", field="preset")
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        self.model_config()  # validates model, sensors and co-training
        self.window_config()

    def model_config(self) -> ModelConfig:
        """The architecture this run trains."""
        if self.preset == "tiny":
            return tiny_model(self.model, sensors=self.sensors, cotrain=self.cotrain)
        return preset(self.model, sensors=self.sensors, cotrain=self.cotrain)

    def window_config(self) -> WindowConfig:
        return WindowConfig.from_dict(self.window)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["betas"] = list(self.betas)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown training option(s) {', '.join(unknown)}")
        kw: dict[str, Any] = {k: tuple(v) if k == "betas" else v for k, v in d.items()}
        return cls(**kw)

    @classmethod
    def from_toml(cls, path: Path, **overrides: Any) -> TrainConfig:
        """Options from a TOML file, then ``overrides`` (command-line values) on top."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError as err:
            raise ConfigError("no such config file", path=path) from err
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"not valid TOML: {err}", path=path) from err
        return cls.from_dict({**data, **overrides})


def tiny_model(model: str, *, sensors: str, cotrain: bool) -> ModelConfig:
    """CPU-sized version of any model: the ``tiny`` preset's widths on that architecture."""
    small = preset("tiny", sensors="V" if model in ("vit", "vit-cnn") else sensors, cotrain=cotrain)
    if model == "mitas":
        return small
    return replace(
        preset(model, sensors=sensors, cotrain=cotrain),
        dim=small.dim,
        heads=small.heads,
        depth=small.depth,
        time_dim=small.time_dim,
        time_hidden=small.time_hidden,
        stem_widths=small.stem_widths,
        norm_groups=small.norm_groups,
        fusion_depth=small.fusion_depth,
        sparsh_uni_depth=2,
        sparsh_fusion_depth=1,
        sparsh_mlp_hidden=128,
        sparsh_evetac_width=64,
        vit_depth=2,
        vit_mlp_hidden=128,
    )


# --- the pieces of a run -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Dist:
    """This process's place in a torchrun job (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> Dist:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        return cls(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")))


def check_run(out: Path, config: TrainConfig, *, resume: bool, force: bool) -> None:
    """Refuse to clobber a run; on resume, the saved configuration must equal ``config``.
    Writes nothing (see :func:`begin_run`)."""
    cfg_path = out / CONFIG_FILE
    if cfg_path.exists():
        if resume:
            saved = json.loads(cfg_path.read_text())
            if saved != config.to_dict():
                diff = sorted(k for k in saved if saved.get(k) != config.to_dict().get(k))
                raise UsageError(
                    f"--resume with other options than the run's ({', '.join(diff)})", path=out
                )
            return
        if not force:
            raise UsageError(
                "folder already holds a run",
                path=out,
                hint="pass --resume to continue or --force to start over",
            )
    elif resume:
        raise UsageError("nothing to resume: the folder holds no run", path=out)


def begin_run(out: Path, config: TrainConfig, *, resume: bool) -> None:
    """Write the run's configuration (after the data opened); a fresh run clears old files."""
    cfg_path = out / CONFIG_FILE
    if resume:
        return
    shutil.rmtree(out / "checkpoints", ignore_errors=True)
    shutil.rmtree(out / "tensorboard", ignore_errors=True)
    (out / METRICS_FILE).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    tmp = cfg_path.with_name(CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps(config.to_dict(), indent=2, sort_keys=True))
    os.replace(tmp, cfg_path)


def make_optimizer(model: MitasPolicy, config: TrainConfig) -> torch.optim.Adam:
    """Adam over two groups: encoder at ``lr_encoder``, head at ``lr_policy``."""
    groups = model.parameter_groups()
    return torch.optim.Adam(
        [
            {"params": groups["encoder"], "lr": config.lr_encoder, "name": "encoder"},
            {"params": groups["head"], "lr": config.lr_policy, "name": "head"},
        ],
        betas=config.betas,
        weight_decay=config.weight_decay,
    )


def lr_factor(step: int, *, steps: int, warmup: int) -> float:
    """Learning-rate multiplier at ``step``: linear warm-up, then cosine decay to 0."""
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, steps - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def set_lr(opt: torch.optim.Optimizer, config: TrainConfig, step: int) -> None:
    f = lr_factor(step, steps=config.steps, warmup=config.warmup_steps)
    for group in opt.param_groups:
        base = config.lr_encoder if group["name"] == "encoder" else config.lr_policy
        group["lr"] = base * f


def step_generator(seed: int, step: int, salt: int = 0) -> torch.Generator:
    """The torch generator of one step: a pure function of (seed, step, salt)."""
    mixed = np.random.SeedSequence([seed, step, salt]).generate_state(2, np.uint32)
    return torch.Generator().manual_seed(int(mixed[0]) << 32 | int(mixed[1]))


def to_model_batch(batch: Mapping[str, Any], device: torch.device) -> dict[str, torch.Tensor]:
    return {
        k: v.to(device) for k, v in batch.items() if isinstance(v, torch.Tensor) and k != "time_ns"
    }


# --- the run ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StepMetrics:
    """What one logged step reports."""

    step: int
    steps: int
    loss: float
    grad_norm: float
    lr_policy: float
    samples_per_s: float
    val_loss: float | None = None


@dataclass(frozen=True, slots=True)
class TrainResult:
    """Where the run lies and how it ended."""

    run: Path
    checkpoint: Path
    steps: int
    final_loss: float
    final_val_loss: float | None
    parameters: dict[str, int]


def _open_datasets(
    data: list[Path], config: TrainConfig, mcfg: ModelConfig, stats: NormStats | None
) -> tuple[Any, Any]:
    from .dataset import WindowDataset

    sensors = mcfg.model_sensors
    common: dict[str, Any] = dict(
        sensors=sensors,
        config=config.window_config(),
        val_fraction=config.val_fraction,
        seed=config.seed,
    )
    train_ds = WindowDataset(data, split="train", stats=stats, **common)
    val_ds = None
    if config.val_fraction > 0:
        val_ds = WindowDataset(data, split="val", stats=train_ds.stats, **common)
    return train_ds, val_ds


def _validate(model: nn.Module, ds: Any, config: TrainConfig, device: torch.device) -> float:
    """Mean loss over ``val_batches`` fixed batches of the validation split (same every time)."""
    policy = unwrap(model)
    policy.eval()
    sampler = StepBatchSampler(
        n=len(ds),
        batch_size=min(config.batch_size, len(ds)),
        seed=config.seed + 1,
        start=0,
        steps=config.val_batches,
    )
    losses = []
    with torch.no_grad():
        for i, idx in enumerate(sampler):
            batch = torch.utils.data.default_collate([ds[j] for j in idx])
            losses.append(
                float(
                    policy.loss(
                        to_model_batch(batch, device), generator=step_generator(config.seed, i, 1)
                    )
                )
            )
    policy.train()
    return float(np.mean(losses))


def train(
    data: list[Path],
    out: Path,
    config: TrainConfig,
    *,
    resume: bool = False,
    force: bool = False,
    device: str = "cpu",
    on_step: Callable[[StepMetrics], None] | None = None,
) -> TrainResult:
    """Train a policy on the episodes in ``data`` into the run folder ``out``."""
    env = Dist.from_env()
    dev = torch.device(device if env.world == 1 or device != "cuda" else f"cuda:{env.local_rank}")
    if env.world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    check_run(out, config, resume=resume, force=force)
    mcfg = config.model_config()
    ckpt = load_checkpoint(out) if resume and latest_checkpoint(out) else None
    stats = NormStats.from_dict(ckpt.meta["stats"]) if ckpt else None
    train_ds, val_ds = _open_datasets(data, config, mcfg, stats)
    fingerprint = train_ds.fingerprint()
    if ckpt is not None and ckpt.meta["data"]["fingerprint"] != fingerprint:
        raise UsageError(
            "--resume with other data than the run was trained on",
            path=out,
            hint="resume with the same episode files, or start a new run",
        )
    if env.main:
        begin_run(out, config, resume=resume)
    if env.world > 1:
        dist.barrier()
    torch.manual_seed(config.seed)
    policy = build_model(mcfg).to(dev)
    opt = make_optimizer(policy, config)
    start = 0
    if ckpt is not None:
        _check_compatible(ckpt.meta, mcfg, out)
        policy.load_state_dict(ckpt.model, strict=True)
        optimizer_from_tensors(opt, ckpt.optimizer, ckpt.meta["optimizer"])
        start = ckpt.step
    if env.main:
        train_ds.stats.save(out / STATS_FILE)
    model: nn.Module = policy
    if env.world > 1:
        model = nn.parallel.DistributedDataParallel(
            Objective(policy), device_ids=[dev.index] if dev.type == "cuda" else None
        )
    sampler = StepBatchSampler(
        n=len(train_ds),
        batch_size=config.batch_size,
        seed=config.seed,
        start=start,
        steps=config.steps,
        rank=env.rank,
        world=env.world,
    )
    loader = torch.utils.data.DataLoader(
        train_ds, batch_sampler=sampler, num_workers=config.num_workers, persistent_workers=False
    )
    meta = {
        "train_config": config.to_dict(),
        "model_config": mcfg.to_dict(),
        "sensors": list(mcfg.sensors),
        "stats": train_ds.stats.to_dict(),
        "data": {
            "episodes": [str(p) for p in train_ds.episodes],
            "fingerprint": fingerprint,
        },
        "windows": train_ds.describe(),
    }
    metrics = open(out / METRICS_FILE, "a") if env.main else None  # noqa: SIM115
    board = _tensorboard(out) if env.main else None
    loss_v, val_v, last_ckpt = float("nan"), None, latest_checkpoint(out)
    tick = time.perf_counter()
    try:
        for step, batch in zip(range(start, config.steps), loader, strict=True):
            set_lr(opt, config, step)
            loss = policy_loss(model, to_model_batch(batch, dev), config, step, env)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad = float(nn.utils.clip_grad_norm_(policy.parameters(), config.grad_clip))
            opt.step()
            loss_v = float(loss.detach())
            now = time.perf_counter()
            record: dict[str, Any] = {
                "step": step + 1,
                "loss": loss_v,
                "grad_norm": grad,
                "lr_policy": opt.param_groups[1]["lr"],
                "lr_encoder": opt.param_groups[0]["lr"],
                "samples_per_s": config.batch_size / max(now - tick, 1e-9),
            }
            tick = now
            done = step + 1
            if val_ds is not None and (
                (config.val_every and done % config.val_every == 0) or done == config.steps
            ):
                val_v = _validate(model, val_ds, config, dev)
                record["val_loss"] = val_v
            if metrics is not None:
                metrics.write(json.dumps(record) + "\n")
                metrics.flush()
            if board is not None:
                for key, value in record.items():
                    if key != "step":
                        board.add_scalar(f"train/{key}", value, done)
            if env.main and (done % config.checkpoint_every == 0 or done == config.steps):
                tensors, scalars = optimizer_to_tensors(opt)
                last_ckpt = save_checkpoint(
                    out,
                    step=done,
                    model=policy.state_dict(),
                    optimizer=tensors,
                    meta={**meta, "optimizer": scalars, "loss": loss_v, "val_loss": val_v},
                    keep=config.keep_checkpoints,
                )
            if on_step is not None and env.main:
                on_step(
                    StepMetrics(
                        done,
                        config.steps,
                        loss_v,
                        grad,
                        record["lr_policy"],
                        record["samples_per_s"],
                        record.get("val_loss"),
                    )
                )
    finally:
        if metrics is not None:
            metrics.close()
        if board is not None:
            board.close()
    if env.world > 1:
        dist.barrier()  # rank 0 has written the final checkpoint
        last_ckpt = latest_checkpoint(out)
    if last_ckpt is None:
        raise CheckpointError("run ended without a checkpoint", path=out)
    return TrainResult(out, last_ckpt, config.steps, loss_v, val_v, policy.count_parameters())


def _tensorboard(out: Path) -> Any:
    """A TensorBoard writer into ``out/tensorboard`` when the tensorboard package is installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # optional: metrics.jsonl always has everything
        return None
    return SummaryWriter(log_dir=str(out / "tensorboard"))


def unwrap(model: nn.Module) -> MitasPolicy:
    """The policy inside a DDP-wrapped :class:`Objective` (or the policy itself)."""
    if isinstance(model, nn.parallel.DistributedDataParallel):
        return cast(MitasPolicy, model.module.policy)
    return cast(MitasPolicy, model)


class Objective(nn.Module):
    """Stateless adapter that exposes the policy's loss as ``forward``, so that DDP (which
    all-reduces gradients in its forward/backward hooks) can call it."""

    def __init__(self, policy: MitasPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, batch: Mapping[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        return self.policy.loss(batch, **kwargs)


def sample_noise(
    seed: int, step: int, positions: range, *, horizon: int, action_dim: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flow-matching draws (x0 (B, H, d_a), t (B,)) of the given positions of a step's global
    batch: each a pure function of (seed, step, position), so any split across processes draws
    the same numbers as one process."""
    x0, t = [], []
    for pos in positions:
        g = step_generator(seed, step, 10_000 + pos)
        x0.append(torch.randn(horizon, action_dim, generator=g))
        t.append(torch.rand(1, generator=g))
    return torch.stack(x0), torch.cat(t)


def policy_loss(
    model: nn.Module, batch: Mapping[str, torch.Tensor], config: TrainConfig, step: int, env: Dist
) -> torch.Tensor:
    """The loss of this process's shard of step ``step``'s global batch.

    Under DDP the shard's masked mean is rescaled by its share of the global mask count (summed
    across processes), so the all-reduced gradient equals that of the global batch's loss.
    """
    n = int(batch["action"].shape[0])
    per = config.batch_size // env.world
    policy = unwrap(model)
    cfg = policy.config
    noise, t = sample_noise(
        config.seed,
        step,
        range(env.rank * per, env.rank * per + n),
        horizon=cfg.horizon,
        action_dim=cfg.action_dim,
    )
    dev = batch["action"].device
    gen = step_generator(config.seed, step, 1)  # co-training's split (same on every rank)
    kwargs = {"noise": noise.to(dev), "t": t.to(dev), "generator": gen}
    if not isinstance(model, nn.parallel.DistributedDataParallel):
        return policy.loss(batch, **kwargs)  # type: ignore[arg-type]
    mask = batch.get("action_mask")
    count = (mask.sum() if mask is not None else torch.tensor(n * cfg.horizon)).to(torch.float64)
    total = count.clone()
    dist.all_reduce(total)
    loss: torch.Tensor = model(batch, **kwargs)
    return loss * (count * env.world / total.clamp_min(1.0)).to(loss.dtype)


def model_config_from_json(d: Mapping[str, Any]) -> ModelConfig:
    """The ``model_config`` stored in a checkpoint (``ModelConfig.to_dict``) as a config."""
    try:
        return ModelConfig.from_dict(d)
    except (ConfigError, TypeError) as err:
        raise CheckpointError(f"checkpoint's model config does not fit this mitas: {err}") from err


def _check_compatible(meta: Mapping[str, Any], mcfg: ModelConfig, path: Path) -> None:
    saved = model_config_from_json(meta["model_config"])
    if saved != mcfg:
        raise CheckpointError(
            f"checkpoint is for {saved.label()}, this run trains {mcfg.label()}", path=path
        )
