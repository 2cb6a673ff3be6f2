"""Load a trained run for inference: the deployed policy, its statistics and window parameters."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from mitas_data.data.stats import NormStats
from mitas_data.data.windows import WindowConfig
from mitas_data.errors import CheckpointError
from mitas_data.model import MitasPolicy, build_model
from mitas_data.training.checkpoint import Checkpoint, load_checkpoint
from mitas_data.training.config import TrainConfig, model_config_from_json


@dataclass(frozen=True, slots=True)
class LoadedRun:
    """A checkpoint made ready to act.

    Attributes:
        policy: the deployed policy (a co-trained model without its Evetac branch), eval mode.
        train_config: the run's training options; window: its window parameters.
        stats: normalisation statistics the policy was trained with.
        checkpoint: where it came from.
    """

    policy: MitasPolicy
    train_config: TrainConfig
    window: WindowConfig
    stats: NormStats
    checkpoint: Checkpoint

    @property
    def sensors(self) -> tuple[str, ...]:
        return self.policy.config.sensors

    @property
    def trained_tasks(self) -> list[str]:
        """The tasks of the episodes the run was trained on (empty when not recorded)."""
        return list(self.checkpoint.meta.get("data", {}).get("tasks") or [])

    @property
    def trained_revisions(self) -> dict[str, list[str]] | None:
        """Per task, the sim task revisions of its training episodes (``Task.revision``); None
        for a checkpoint written before runs recorded them."""
        revs = self.checkpoint.meta.get("data", {}).get("task_revisions")
        return None if revs is None else {str(t): [str(r) for r in v] for t, v in revs.items()}


def load_run(run: str | Path, *, device: str = "cpu") -> LoadedRun:
    """Load the newest checkpoint of ``run`` (or a checkpoint folder). Never unpickles."""
    ck = load_checkpoint(Path(run), weights_only=True)
    try:
        mcfg = model_config_from_json(ck.meta["model_config"])
        tcfg = TrainConfig.from_dict(ck.meta["train_config"])
        stats = NormStats.from_dict(ck.meta["stats"])
    except KeyError as err:
        raise CheckpointError(f"checkpoint meta lacks {err}", path=ck.path) from err
    model = build_model(mcfg)
    try:
        model.load_state_dict(ck.model, strict=True)
    except RuntimeError as err:
        raise CheckpointError(
            f"weights do not fit {mcfg.label()}: {str(err).splitlines()[0]}", path=ck.path
        ) from err
    policy = model.deployed() if mcfg.cotrain else model
    policy = policy.to(torch.device(device)).eval()
    stats.check(policy.config.sensors)
    return LoadedRun(policy, tcfg, tcfg.window_config(), stats, ck)
