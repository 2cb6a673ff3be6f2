"""Why a policy fails: do its features determine what the sim knows? (``mitas probe RUN``).

For held-out episodes recorded in the simulated rig, every episode's privileged in-hand pose
(``in_hand_u_mm``, ``in_hand_v_mm``, ``in_hand_yaw_deg`` of its ``mitas.outcome`` record for
``key_insertion``; ``in_hand_u_mm``, ``in_hand_tilt_deg`` for ``wiping``: :data:`TARGET_SETS`;
the grasp that GelSight must reveal) is regressed from three levels of each of the policy's sensors:

* ``input``: the normalised model input, average-pooled to a 6 × 8 grid per channel (and, for
  Evetac, its absolute value too): is the information in what the model is fed?
* ``stem``: the sensor's tokens straight out of its CNN stem and embedding (B, n_s·D): has the
  stem kept it?
* ``tokens``: the sensor's conditioning tokens after fusion, what the DiT head attends to: does
  the head get it?

Each is a ridge regression cross-validated over episodes (:func:`~mitas_data.functional.probe.
ridge_cv`), reported as held-out R² and rms error. High ``input`` and low ``stem`` means the
encoder has not learnt to read the quantity; high ``tokens`` with a failing policy means the
head does not use it.

Contact state: when every episode holds the sim's contact trace (the contact force at each
logged pose, :data:`~mitas_data.data.privileged.CONTACT_TARGET`; recorded by the sim since it
was added), ``contact_force_n`` (N) is probed as well, per window, at the window's time.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from mitas_data.data.dataset import WindowDataset, find_episodes, to_model_batch
from mitas_data.data.privileged import (
    CONTACT_TARGET,
    TARGET_SETS,
    TARGETS,
    contact_traces,
    force_at,
    privileged_targets,
    targets_of,
)
from mitas_data.evaluation.runs import load_run
from mitas_data.functional.probe import ProbeScore, ridge_cv
from mitas_data.model.encoder import MitasEncoder

#: re-exported from :mod:`mitas_data.data.privileged`, where they live
__all__ = ["LEVELS", "TARGETS", "TARGET_SETS", "ProbeReport", "privileged_targets", "probe_run"]
__all__ += ["targets_of", "window_rows"]
LEVELS = ("input", "stem", "tokens")
_POOL = (6, 8)


@dataclass(frozen=True, slots=True)
class ProbeReport:
    """Held-out probe scores: ``scores[sensor][level][target]``; over ``windows`` windows of
    ``episodes`` episodes, ``folds`` episode-wise folds, ridge ``alpha``; ``targets`` maps each
    probed quantity to its unit."""

    run: Path
    episodes: int
    windows: int
    folds: int
    alpha: float
    scores: dict[str, dict[str, dict[str, ProbeScore]]]
    targets: dict[str, str]  # the probed quantities and their units (TARGET_SETS)

    def to_json(self) -> dict[str, Any]:
        return {
            "run": str(self.run),
            "episodes": self.episodes,
            "windows": self.windows,
            "folds": self.folds,
            "alpha": self.alpha,
            "targets": self.targets,
            "scores": {
                s: {
                    lv: {t: {"r2": v.r2, "rms": v.rms, "std": v.std} for t, v in by_t.items()}
                    for lv, by_t in by_level.items()
                }
                for s, by_level in self.scores.items()
            },
        }


def _pooled(x: torch.Tensor, *, events: bool) -> torch.Tensor:
    b, h, w = x.shape[0], x.shape[-2], x.shape[-1]
    flat = x.reshape(b, -1, h, w)
    parts = [flat, flat.abs()] if events else [flat]
    return torch.cat([F.adaptive_avg_pool2d(p, _POOL).reshape(b, -1) for p in parts], dim=1)


def window_rows(ds: WindowDataset, per_episode: int | None) -> np.ndarray:
    """Dataset rows probed: ``per_episode`` evenly spaced windows of every episode, its first
    and last included (all when None; 1: the first window only, at the reset)."""
    rows = []
    for e in range(len(ds.episodes)):
        mine = np.asarray(ds.episode_rows(e))
        if per_episode is not None and len(mine) > per_episode:
            mine = mine[np.linspace(0, len(mine) - 1, per_episode).round().astype(int)]
        rows.append(mine)
    return np.concatenate(rows)


def probe_run(
    run: str | Path,
    data: Sequence[str | Path],
    *,
    windows_per_episode: int | None = 8,
    folds: int = 5,
    alpha: float = 1.0,
    batch_size: int = 32,
    seed: int = 0,
    out: Path | None = None,
    device: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
) -> ProbeReport:
    """Probe ``run``'s features on the episodes of ``data`` (module docstring); saved as JSON
    to ``out`` when given."""
    loaded = load_run(run, device=device)
    paths = find_episodes(list(data))
    targets = targets_of(paths)
    truth = privileged_targets(paths, targets)
    traces = contact_traces(paths)
    if traces is not None:
        targets = {**targets, **CONTACT_TARGET}
    ds = WindowDataset(paths, sensors=loaded.sensors, config=loaded.window, stats=loaded.stats)
    target_of = {p: truth[i] for i, p in enumerate(paths)}
    rows = window_rows(ds, windows_per_episode)
    policy, dev = loaded.policy, torch.device(device)
    encoder = policy.encoder
    sensors = loaded.sensors
    modality = np.array(policy.token_modalities(sensors))
    feats: dict[tuple[str, str], list[np.ndarray]] = {(s, lv): [] for s in sensors for lv in LEVELS}
    groups, ys = [], []
    with torch.no_grad():
        for b0 in range(0, len(rows), batch_size):
            batch = ds.batch([int(i) for i in rows[b0 : b0 + batch_size]])
            obs = to_model_batch(batch, dev)
            tokens = policy.encode(obs, sensors)
            for s in sensors:
                feats[(s, "input")].append(_pooled(obs[s], events=s == "evetac").cpu().numpy())
                if isinstance(encoder, MitasEncoder):  # baselines have no per-sensor stem
                    stem = encoder.stem_tokens(obs, s)
                    feats[(s, "stem")].append(stem.flatten(1).cpu().numpy())
                feats[(s, "tokens")].append(tokens[:, modality == s].flatten(1).cpu().numpy())
            episodes = batch["episode"].numpy()
            groups.append(episodes)
            y_batch = np.stack([target_of[ds.episodes[int(e)]] for e in episodes])
            if traces is not None:  # the contact force at each window's time
                t_ns, force = batch["time_ns"].numpy(), np.zeros(len(episodes))
                for e in np.unique(episodes):
                    mine = episodes == e
                    force[mine] = force_at(traces[ds.episodes[int(e)]], t_ns[mine])
                y_batch = np.column_stack([y_batch, force])
            ys.append(y_batch)
            if progress:
                progress(min(len(rows), b0 + batch_size), len(rows))
    g, y = np.concatenate(groups), np.concatenate(ys)
    scores: dict[str, dict[str, dict[str, ProbeScore]]] = {}
    for (s, lv), parts in feats.items():
        if not parts:
            continue
        fit = ridge_cv(np.concatenate(parts), y, g, alpha=alpha, folds=folds, seed=seed)
        scores.setdefault(s, {})[lv] = dict(zip(targets, fit, strict=True))
    report = ProbeReport(Path(run), len(np.unique(g)), len(rows), folds, alpha, scores, targets)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report.to_json(), indent=2))
    return report
