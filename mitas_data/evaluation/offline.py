"""Offline evaluation of a trained run on held-out episodes (``mitas eval RUN --data``).

For every window the policy samples an action chunk (K Euler steps from noise seeded per window)
and is compared with the demonstrated chunk over the real (unpadded) steps: mean squared error
per action dimension, in normalised units ([-1, 1]) and in physical units (m, m, m, rad), overall
and per task. Closed-loop evaluation in the simulated rig is
:mod:`mitas_data.evaluation.closed_loop`.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mitas_data.data.dataset import to_model_batch
from mitas_data.episode import EpisodeReader
from mitas_data.evaluation.runs import load_run
from mitas_data.functional import minmax_unnormalize
from mitas_data.training.sampling import step_generator

DIMS = ("dx", "dy", "dz", "dyaw")
_SALT_EVAL = 7  # step_generator salt of the evaluation noise


@dataclass(frozen=True, slots=True)
class OfflineMetrics:
    """Action MSE per dimension: ``normalised`` and ``physical`` (m² for dx..dz, rad² for dyaw),
    overall and per task, over ``windows`` windows of ``episodes`` episodes."""

    windows: int
    episodes: int
    normalised: dict[str, float]
    physical: dict[str, float]
    per_task: dict[str, dict[str, Any]]

    def to_json(self) -> dict[str, Any]:
        return {
            "windows": self.windows,
            "episodes": self.episodes,
            "mse_normalised": self.normalised,
            "mse_physical": self.physical,
            "per_task": self.per_task,
        }


def _mse(err: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    m = mask[..., None].astype(np.float64)
    per_dim = (err * m).sum(axis=(0, 1)) / max(m.sum(), 1.0)
    return {d: float(v) for d, v in zip(DIMS, per_dim, strict=True)}


def window_noise(seed: int, rows: range, *, horizon: int, action_dim: int) -> torch.Tensor:
    """The initial flow noise x0 (len(rows), H, d_a) of windows ``rows``: a pure function of
    (seed, window index), so the metrics do not depend on the batch size."""
    return torch.stack(
        [
            torch.randn(horizon, action_dim, generator=step_generator(seed, i, _SALT_EVAL))
            for i in rows
        ]
    )


def evaluate_offline(
    run: str | Path,
    data: list[Path],
    *,
    steps: int = 10,
    batch_size: int = 32,
    seed: int = 0,
    out: Path | None = None,
    device: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
) -> OfflineMetrics:
    """Offline action-chunk errors of ``run`` on every window of ``data``; saved as JSON to
    ``out`` when given."""
    from mitas_data.data.dataset import WindowDataset

    loaded = load_run(run, device=device)
    ds = WindowDataset(data, sensors=loaded.sensors, config=loaded.window, stats=loaded.stats)
    tasks = []
    for path in ds.episodes:
        with EpisodeReader(path) as ep:
            tasks.append(ep.info.task)
    lo, hi = loaded.stats.action.min, loaded.stats.action.max
    errs_n: list[np.ndarray] = []
    errs_p: list[np.ndarray] = []
    masks: list[np.ndarray] = []
    task_of: list[str] = []
    n = len(ds)
    dev = torch.device(device)
    cfg = loaded.policy.config
    for b0 in range(0, n, batch_size):
        rows = range(b0, min(n, b0 + batch_size))
        batch = ds.batch(list(rows))
        obs = to_model_batch(batch, dev)
        noise = window_noise(seed, rows, horizon=cfg.horizon, action_dim=cfg.action_dim)
        pred = loaded.policy.sample(obs, steps=steps, noise=noise.to(dev))
        p = pred.cpu().numpy().astype(np.float64)
        y = batch["action"].numpy().astype(np.float64)
        errs_n.append((p - y) ** 2)
        errs_p.append((minmax_unnormalize(p, lo, hi) - minmax_unnormalize(y, lo, hi)) ** 2)
        masks.append(batch["action_mask"].numpy())
        task_of.extend(tasks[int(e)] for e in batch["episode"])
        if progress:
            progress(min(n, b0 + batch_size), n)
    en, ep_, mk = np.concatenate(errs_n), np.concatenate(errs_p), np.concatenate(masks)
    per_task: dict[str, dict[str, Any]] = {}
    names = np.array(task_of)
    for task in sorted(set(task_of)):
        sel = names == task
        per_task[task] = {
            "windows": int(sel.sum()),
            "mse_normalised": _mse(en[sel], mk[sel]),
            "mse_physical": _mse(ep_[sel], mk[sel]),
        }
    metrics = OfflineMetrics(n, len(ds.episodes), _mse(en, mk), _mse(ep_, mk), per_task)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(metrics.to_json(), indent=2))
    return metrics
