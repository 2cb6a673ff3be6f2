"""Planners: what turns one observation into an action chunk in physical units.

Closed-loop evaluation (:class:`~mitas_data.evaluation.closed_loop.PolicyActor`) asks a planner
for a chunk whenever the previous one is used up. Two kinds exist:

- :class:`TorchPlanner`: a trained run folder (``load_run``), the policy in PyTorch;
- :class:`~mitas_data.evaluation.onnx_policy.OnnxPolicy`: a file written by
  ``mitas export onnx``, run by ONNX Runtime or OpenVINO without torch.

:func:`load_planner` picks by the path (``*.onnx`` files are exported policies).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mitas_data.data.windows import WindowConfig
from mitas_data.errors import UsageError
from mitas_data.evaluation.onnx_policy import check_noise_scale

if TYPE_CHECKING:
    from mitas_data.evaluation.runs import LoadedRun


class Planner(Protocol):
    """One observation -> a chunk of physical actions."""

    sensors: tuple[str, ...]
    window: WindowConfig
    horizon: int
    trained_tasks: list[str]
    trained_revisions: dict[str, list[str]] | None

    def plan(
        self,
        obs: dict[str, Any],
        *,
        seed: int,
        index: int,
        flow_steps: int,
        noise_scale: float = 1.0,
    ) -> NDArray[np.float64]:
        """Actions (H, 4) [m, m, m, rad] for ``obs`` (sensor -> one observation array); the
        flow's start noise is a pure function of (seed, index), times ``noise_scale`` (1: sample
        as trained, x0 ~ N(0, I); 0: the flow from x0 = 0, the same chunk for every seed)."""
        ...


class TorchPlanner:
    """A loaded run as a planner (noise from ``step_generator(seed, index, 3)``)."""

    def __init__(self, loaded: LoadedRun) -> None:
        self.loaded = loaded
        self.sensors = loaded.sensors
        self.window = loaded.window
        self.horizon = loaded.policy.config.horizon
        self.trained_tasks = loaded.trained_tasks
        self.trained_revisions = loaded.trained_revisions
        self.device = next(loaded.policy.parameters()).device

    def plan(
        self,
        obs: dict[str, Any],
        *,
        seed: int,
        index: int,
        flow_steps: int,
        noise_scale: float = 1.0,
    ) -> NDArray[np.float64]:
        import torch

        from mitas_data.functional import minmax_unnormalize
        from mitas_data.training.sampling import step_generator

        check_noise_scale(noise_scale)
        policy = self.loaded.policy
        batch = {k: torch.from_numpy(v)[None].to(self.device) for k, v in obs.items()}
        x0 = policy.start_noise(1, self.device, step_generator(seed, index, 3)) * noise_scale
        chunk = policy.sample(batch, steps=flow_steps, noise=x0)
        stats = self.loaded.stats.action
        acts = minmax_unnormalize(chunk[0].cpu().numpy(), stats.min, stats.max)
        return acts.astype(np.float64)


def is_exported(path: str | Path) -> bool:
    """Whether ``path`` names an exported policy (``mitas export onnx``) rather than a run."""
    return Path(path).suffix == ".onnx"


def load_planner(
    path: str | Path,
    *,
    device: str = "cpu",
    threads: int | None = None,
    runtime: str | None = None,
) -> Planner:
    """A run folder / checkpoint folder (PyTorch) or an exported ``.onnx`` policy.
    ``threads``: the runtime's CPU threads (the ONNX runtime's, or ``torch.set_num_threads``,
    which is process-wide); None keeps the runtime's default. ``runtime``: for an exported
    policy, one of :data:`~mitas_data.evaluation.onnx_policy.RUNTIMES` (default
    ``onnxruntime``); a run folder takes none."""
    if is_exported(path):
        from mitas_data.evaluation.onnx_policy import OnnxPolicy

        return OnnxPolicy(path, threads=threads, runtime=runtime or "onnxruntime")
    if runtime is not None:
        raise UsageError(
            "a runtime is chosen for an exported policy (.onnx); a run folder runs in torch",
            path=path,
            hint="mitas export onnx RUN -o policy.onnx",
        )
    import torch

    from mitas_data.evaluation.runs import load_run

    if threads is not None:
        torch.set_num_threads(threads)
    return TorchPlanner(load_run(path, device=device))
