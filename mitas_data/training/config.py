"""Training options: :class:`TrainConfig` (every option of a run, the keys of ``--config
FILE.toml``) and the architecture each option set trains (``tiny`` or ``paper`` widths).

Importing this module does not import torch: loading a run for inference reads its options
without the training loop.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from mitas_data.data.windows import WindowConfig
from mitas_data.errors import CheckpointError, ConfigError
from mitas_data.model.config import MODEL_KINDS, ModelConfig, preset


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
    #: scale the stem centres' EMA momentum by the learning-rate factor, so that the running
    #: means move at the pace of the weights (MitasEncoder; False: a constant momentum, as
    #: every run before 2026-12-22)
    centre_with_lr: bool = True
    val_fraction: float = 0.1  # share of episodes held out for validation
    val_every: int = 200  # steps between validation losses (0: only at the end)
    val_batches: int = 4  # batches per validation
    checkpoint_every: int = 500  # steps between checkpoints (always one at the end)
    keep_checkpoints: int = 3  # newest checkpoints kept
    num_workers: int = 0  # DataLoader worker processes
    seed: int = 0  # seeds the split, the batch order, noise and initialisation
    start_steps: int = 0  # the first N control steps of every episode ...
    start_repeat: int = 1  # ... are drawn this many times as often (1: every window alike)
    window: dict[str, Any] = field(default_factory=dict)  # WindowConfig overrides
    #: ModelConfig overrides on top of the preset, e.g. {mean_prior = true, fusion_depth = 1}
    model_options: dict[str, Any] = field(default_factory=dict)
    #: Evetac augmentation in training (validation and deployment see the windows as they
    #: are): each event (a non-zero pixel of a stacked frame) is dropped with probability
    #: ``event_drop``, and about a share ``event_noise`` of the pixels get a spurious event
    #: where there is none (ON 60 %, like the sensor's leak noise), drawn afresh every step, so
    #: that a window's own events cannot be memorised (objective.augment_events). 0 = off.
    event_drop: float = 0.0
    event_noise: float = 0.0
    #: warm start: a run or checkpoint folder whose weights start this run. Every parameter and
    #: buffer of the same name and shape is copied (training.warm.warm_start); the rest keeps its
    #: initialisation, e.g. V+G+E's Evetac branch when starting from a trained V+G. The optimiser
    #: and the schedule start afresh. "" = from scratch.
    init_from: str = ""
    #: with ``init_from``: the copied parameters stay as they are and only the fresh ones train
    #: (for V+G+E from V+G: Evetac's stem, embedding and prior readout); False: all of them train
    freeze_copied: bool = False

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "val_batches"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=name)
        for name in ("lr_policy", "lr_encoder", "grad_clip"):
            if not float(getattr(self, name)) > 0:
                raise ConfigError(f"must be > 0, got {getattr(self, name)}", field=name)
        if int(self.start_steps) < 0:
            raise ConfigError(f"must be >= 0, got {self.start_steps}", field="start_steps")
        if int(self.start_repeat) < 1:
            raise ConfigError(f"must be >= 1, got {self.start_repeat}", field="start_repeat")
        for name in ("event_drop", "event_noise"):
            if not 0 <= float(getattr(self, name)) < 1:
                raise ConfigError(f"must be in [0, 1), got {getattr(self, name)}", field=name)
        if self.freeze_copied and not self.init_from:
            raise ConfigError(
                "freezes the weights a warm start copies: set init_from", field="freeze_copied"
            )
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
        if self.window_config().n_obs != 1:
            raise ConfigError(
                "the models take one observation step (n_obs = 1); the paper's history of 4 "
                "steps is not built",
                field="window.n_obs",
            )

    def model_config(self) -> ModelConfig:
        """The architecture this run trains: the preset, then ``model_options`` on top."""
        if self.preset == "tiny":
            base = tiny_model(self.model, sensors=self.sensors, cotrain=self.cotrain)
        else:
            base = preset(self.model, sensors=self.sensors, cotrain=self.cotrain)
        if not self.model_options:
            return base
        fixed = {"model", "sensors", "cotrain"} & set(self.model_options)
        if fixed:
            raise ConfigError(
                f"set {', '.join(sorted(fixed))} as training options, not model options",
                field="model_options",
            )
        data = {**base.to_dict(), **self.model_options}
        return ModelConfig.from_dict(data)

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


def model_config_from_json(d: Mapping[str, Any]) -> ModelConfig:
    """The ``model_config`` stored in a checkpoint (``ModelConfig.to_dict``) as a config."""
    try:
        return ModelConfig.from_dict(d)
    except (ConfigError, TypeError) as err:
        raise CheckpointError(f"checkpoint's model config does not fit this mitas: {err}") from err
