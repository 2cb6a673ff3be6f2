"""The training loop: the paper's recipe as a library function (``mitas train`` wraps it).

Recipe (paper, "Training details"): Adam with betas (0.95, 0.999) and weight decay 1e-6, learning
rate 1e-4 for the policy head and 1e-5 for the perception encoder, cosine decay after a linear
warm-up, gradient-norm clipping at 1.0, batch 64. Validation loss on held-out episodes every
``val_every`` steps. Everything random is a function of ``(seed, step)`` (see
:mod:`mitas_data.training.sampling` and :mod:`mitas_data.training.objective`), so ``resume``
continues exactly, and under ``torchrun`` each rank reads its shard of the same global batches
(:mod:`mitas_data.training.distributed`).

A run folder holds ``config.json`` (the resolved configuration), ``metrics.jsonl`` (one JSON
object per step and per validation), ``stats.json`` (normalisation statistics of the training
split), ``checkpoints/`` (:mod:`mitas_data.training.checkpoint`), and ``tensorboard/`` when the
tensorboard package is installed.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mitas_data.data.dataset import WindowDataset, to_model_batch, to_model_inputs
from mitas_data.data.privileged import privileged_targets
from mitas_data.data.stats import NormStats
from mitas_data.errors import CheckpointError, ConfigError, UsageError
from mitas_data.model import MitasPolicy, ModelConfig, build_model
from mitas_data.outputs import atomic_output
from mitas_data.training.checkpoint import (
    latest_checkpoint,
    load_checkpoint,
    optimizer_from_tensors,
    optimizer_to_tensors,
    save_checkpoint,
)
from mitas_data.training.config import TrainConfig, model_config_from_json
from mitas_data.training.distributed import Dist, unwrap, wrap
from mitas_data.training.objective import policy_loss
from mitas_data.training.sampling import StepBatchSampler, start_pool, step_generator
from mitas_data.training.warm import freeze, load_source, warm_start

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
STATS_FILE = "stats.json"


# --- the run folder and the optimiser -----------------------------------------------------------


def check_run(out: Path, config: TrainConfig, *, resume: bool, force: bool) -> None:
    """Refuse to clobber a run; on resume, the saved configuration must equal ``config``.
    Writes nothing (see :func:`begin_run`)."""
    cfg_path = out / CONFIG_FILE
    if cfg_path.exists():
        if resume:
            diff = config_diff(json.loads(cfg_path.read_text()), config)
            if diff:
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


def config_diff(saved: Mapping[str, Any], config: TrainConfig) -> list[str]:
    """The options in which a run's saved ``config.json`` differs from ``config``, sorted. An
    option the saved file lacks (written before the option existed) counts as its default."""
    try:
        resolved = TrainConfig.from_dict(saved).to_dict()
    except ConfigError:  # options this mitas does not know: compared as they are
        resolved = dict(saved)
    now = config.to_dict()
    return sorted(k for k in set(resolved) | set(now) if resolved.get(k) != now.get(k))


def begin_run(out: Path, config: TrainConfig, *, resume: bool, from_step: int = 0) -> None:
    """Write the run's configuration (after the data opened); a fresh run clears old files. A
    resumed run continues from its checkpoint at ``from_step``: the ``metrics.jsonl`` records of
    later steps (written before the interruption, past the last checkpoint) are dropped, since
    those steps run again."""
    cfg_path = out / CONFIG_FILE
    if resume:
        metrics = out / METRICS_FILE
        if metrics.exists():
            lines = metrics.read_text().splitlines(keepends=True)
            kept = [ln for ln in lines if ln.strip() and json.loads(ln)["step"] <= from_step]
            if len(kept) != len(lines):
                with atomic_output(metrics) as tmp:
                    tmp.write_text("".join(kept))
        return
    shutil.rmtree(out / "checkpoints", ignore_errors=True)
    shutil.rmtree(out / "tensorboard", ignore_errors=True)
    (out / METRICS_FILE).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_output(cfg_path) as tmp:
        tmp.write_text(json.dumps(config.to_dict(), indent=2, sort_keys=True))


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


def set_lr(opt: torch.optim.Optimizer, config: TrainConfig, step: int) -> float:
    """Set both groups' learning rates for ``step``; return the factor (:func:`lr_factor`)."""
    f = lr_factor(step, steps=config.steps, warmup=config.warmup_steps)
    for group in opt.param_groups:
        base = config.lr_encoder if group["name"] == "encoder" else config.lr_policy
        group["lr"] = base * f
    return f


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


def open_datasets(
    data: list[Path], config: TrainConfig, *, stats: NormStats | None = None
) -> tuple[WindowDataset, WindowDataset | None]:
    """The training and validation splits of ``data`` (statistics from the training split)."""
    common: dict[str, Any] = dict(
        sensors=config.model_config().model_sensors,
        config=config.window_config(),
        val_fraction=config.val_fraction,
        seed=config.seed,
    )
    train_ds = WindowDataset(data, split="train", stats=stats, **common)
    val_ds = None
    if config.val_fraction > 0:
        val_ds = WindowDataset(data, split="val", stats=train_ds.stats, **common)
    return train_ds, val_ds


def grasp_tables(
    train_ds: WindowDataset, val_ds: WindowDataset | None, targets: tuple[str, ...]
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Each split's privileged quantities per episode (E, k) float32, for the grasp read-out
    (``ModelConfig.grasp_targets``), standardised by the training split's mean and std."""
    y = privileged_targets(train_ds.episodes, targets)
    mean, std = y.mean(0), np.maximum(y.std(0), 1e-6)

    def table(z: np.ndarray) -> torch.Tensor:
        return torch.as_tensor((z - mean) / std, dtype=torch.float32)

    val = table(privileged_targets(val_ds.episodes, targets)) if val_ds is not None else None
    return table(y), val


def with_grasp(
    batch: dict[str, torch.Tensor], grasp: torch.Tensor | None
) -> dict[str, torch.Tensor]:
    """``batch`` with ``grasp``: its windows' rows of a :func:`grasp_tables` table on the
    batch's device (by the batch's ``episode``); ``batch`` itself when there is no table."""
    return batch if grasp is None else {**batch, "grasp": grasp[batch["episode"]]}


def validation_loss(
    model: nn.Module,
    ds: WindowDataset,
    config: TrainConfig,
    device: torch.device,
    *,
    grasp: torch.Tensor | None = None,
) -> float:
    """Mean loss over ``val_batches`` fixed batches of the validation split (same every time);
    ``grasp``: the split's :func:`grasp_tables` table when the model reads the grasp out.

    It is the training objective's loss: for a co-trained model or one with Evetac dropout, the
    mix of samples with and without Evetac that training sees, not the deployed policy's loss
    (``mitas eval RUN --data`` measures that)."""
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
            batch = to_model_batch(to_model_inputs(ds.batch(idx, compact=True), ds.config), device)
            batch = with_grasp(batch, grasp)
            losses.append(float(policy.loss(batch, generator=step_generator(config.seed, i, 1))))
    policy.train()
    return float(np.mean(losses))


def _task_data(paths: list[Path]) -> dict[str, Any]:
    """The tasks of the training episodes (their metadata), sorted, and for the simulated rig's
    episodes the task revisions they were recorded at (``Task.revision``; unrecorded: 1)."""
    from mitas_data.episode import EpisodeReader
    from mitas_data.episode.spec import TASK_REVISION_KEY

    tasks: set[str] = set()
    revisions: dict[str, set[str]] = {}
    for path in paths:
        with EpisodeReader(path) as ep:
            tasks.add(ep.info.task)
            if ep.info.rig == "sim":
                rev = ep.info.extra.get(TASK_REVISION_KEY, "1")
                revisions.setdefault(ep.info.task, set()).add(rev)
    return {
        "tasks": sorted(tasks),
        "task_revisions": {
            t: sorted(r, key=lambda v: (len(v), v)) for t, r in sorted(revisions.items())
        },
    }


def _run_meta(config: TrainConfig, train_ds: WindowDataset) -> dict[str, Any]:
    """What every checkpoint of the run records besides the weights."""
    mcfg = config.model_config()
    return {
        "train_config": config.to_dict(),
        "model_config": mcfg.to_dict(),
        "sensors": list(mcfg.sensors),
        "stats": train_ds.stats.to_dict(),
        "data": {
            "episodes": [str(p) for p in train_ds.episodes],
            "fingerprint": train_ds.fingerprint(),
            **_task_data(train_ds.episodes),
        },
        "windows": train_ds.describe(),
    }


def _batches(
    ds: WindowDataset, config: TrainConfig, start: int, env: Dist
) -> torch.utils.data.DataLoader[Any]:
    """This rank's shard of the global batch of every step from ``start`` on (episode starts
    drawn ``start_repeat`` times as often when asked)."""
    lengths = [len(ds.episode_rows(e)) for e in range(len(ds.episodes))]
    sampler = StepBatchSampler(
        n=len(ds),
        batch_size=config.batch_size,
        seed=config.seed,
        start=start,
        steps=config.steps,
        rank=env.rank,
        world=env.world,
        pool=start_pool(lengths, start_steps=config.start_steps, repeat=config.start_repeat),
    )
    # compact batches (uint8 images, int8 event counts) are converted to float by
    # to_model_inputs, bit-identical to the float fill and 4x fewer bytes to fill and move
    return ds.batch_loader(
        sampler, num_workers=config.num_workers, persistent_workers=False, compact=True
    )


def _optimizer_step(
    model: nn.Module,
    opt: torch.optim.Optimizer,
    batch: Mapping[str, torch.Tensor],
    config: TrainConfig,
    step: int,
    env: Dist,
) -> tuple[float, float]:
    """One optimiser step of the recipe; returns (loss, gradient norm before clipping)."""
    pace = set_lr(opt, config, step)
    loss = policy_loss(model, batch, config, step, env)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    grad = float(nn.utils.clip_grad_norm_(unwrap(model).parameters(), config.grad_clip))
    opt.step()
    unwrap(model).update_statistics(rate=pace if config.centre_with_lr else 1.0)
    return float(loss.detach()), grad


class _Log:
    """``metrics.jsonl`` and TensorBoard of rank 0 (nothing on other ranks)."""

    def __init__(self, out: Path, env: Dist) -> None:
        self.file = open(out / METRICS_FILE, "a") if env.main else None  # noqa: SIM115
        self.board = _tensorboard(out) if env.main else None

    def write(self, record: Mapping[str, Any]) -> None:
        if self.file is not None:
            self.file.write(json.dumps(record) + "\n")
            self.file.flush()
        if self.board is not None:
            for key, value in record.items():
                if key != "step":
                    self.board.add_scalar(f"train/{key}", value, record["step"])

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
        if self.board is not None:
            self.board.close()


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
    dev = env.device(device)
    env.init(dev)
    check_run(out, config, resume=resume, force=force)
    mcfg = config.model_config()
    ckpt = load_checkpoint(out) if resume and latest_checkpoint(out) else None
    stats = NormStats.from_dict(ckpt.meta["stats"]) if ckpt else None
    source = None  # the warm start's weights, read before anything is written
    if ckpt is None and config.init_from:
        source = load_source(Path(config.init_from), model_kind=mcfg.model)
    train_ds, val_ds = open_datasets(data, config, stats=stats)
    meta = _run_meta(config, train_ds)
    grasp = val_grasp = None
    if mcfg.grasp_targets:  # the tables on the device once: each step only indexes them
        grasp, val_grasp = grasp_tables(train_ds, val_ds, mcfg.grasp_targets)
        grasp, val_grasp = grasp.to(dev), (val_grasp.to(dev) if val_grasp is not None else None)
    if ckpt is not None and ckpt.meta["data"]["fingerprint"] != meta["data"]["fingerprint"]:
        raise UsageError(
            "--resume with other data than the run was trained on",
            path=out,
            hint="resume with the same episode files, or start a new run",
        )
    if env.main:
        begin_run(out, config, resume=resume, from_step=ckpt.step if ckpt else 0)
        train_ds.stats.save(out / STATS_FILE)
    env.barrier()
    torch.manual_seed(config.seed)
    policy = build_model(mcfg).to(dev)
    opt = make_optimizer(policy, config)
    start = 0
    if ckpt is not None:
        _check_compatible(ckpt.meta, mcfg, out)
        policy.load_state_dict(ckpt.model, strict=True)
        optimizer_from_tensors(opt, ckpt.optimizer, ckpt.meta["optimizer"])
        start = ckpt.step
        if "init_from" in ckpt.meta:
            meta["init_from"] = ckpt.meta["init_from"]
    elif source is not None:  # a fresh warm-started run (a resumed one has them in ckpt)
        meta["init_from"] = warm_start(policy, source)
    if config.freeze_copied:  # fresh or resumed: the same parameters stay fixed
        meta["init_from"]["frozen"] = freeze(policy, meta["init_from"]["copied"])
    model = wrap(policy, env, dev)
    log = _Log(out, env)
    loss_v, val_v, last_ckpt = float("nan"), None, latest_checkpoint(out)
    tick = time.perf_counter()
    try:
        batches = _batches(train_ds, config, start, env)
        for step, batch in zip(range(start, config.steps), batches, strict=True):
            inputs = to_model_batch(to_model_inputs(batch, train_ds.config, device=dev), dev)
            inputs = with_grasp(inputs, grasp)
            loss_v, grad = _optimizer_step(model, opt, inputs, config, step, env)
            now, done = time.perf_counter(), step + 1
            record: dict[str, Any] = {
                "step": done,
                "loss": loss_v,
                "grad_norm": grad,
                "lr_policy": opt.param_groups[1]["lr"],
                "lr_encoder": opt.param_groups[0]["lr"],
                "samples_per_s": config.batch_size / max(now - tick, 1e-9),
            }
            tick = now
            if val_ds is not None and _due(done, config.val_every, config.steps):
                record["val_loss"] = val_v = validation_loss(
                    model, val_ds, config, dev, grasp=val_grasp
                )
            log.write(record)
            if env.main and _due(done, config.checkpoint_every, config.steps):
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
        log.close()
    if env.world > 1:
        env.barrier()  # rank 0 has written the final checkpoint
        last_ckpt = latest_checkpoint(out)
    if last_ckpt is None:
        raise CheckpointError("run ended without a checkpoint", path=out)
    return TrainResult(out, last_ckpt, config.steps, loss_v, val_v, policy.count_parameters())


def _due(done: int, every: int, steps: int) -> bool:
    """Whether a periodic action (every ``every`` steps, 0 = never) and the last step is due."""
    return bool(every and done % every == 0) or done == steps


def _tensorboard(out: Path) -> Any:
    """A TensorBoard writer into ``out/tensorboard`` when the tensorboard package is installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # optional: metrics.jsonl always has everything
        return None
    return SummaryWriter(log_dir=str(out / "tensorboard"))


def _check_compatible(meta: Mapping[str, Any], mcfg: ModelConfig, path: Path) -> None:
    saved = model_config_from_json(meta["model_config"])
    if saved != mcfg:
        raise CheckpointError(
            f"checkpoint is for {saved.label()}, this run trains {mcfg.label()}", path=path
        )
