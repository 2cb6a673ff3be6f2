"""Cross-attention of a trained policy to each sensor modality over an episode.

The policy is replayed over every control step of the episode (one observation window per
``action`` message, exactly as in training: :class:`~mitas_data.data.dataset.WindowDataset` with the
run's sensors, window parameters and statistics). For each step it samples an action chunk
with ``flow_steps`` Euler steps from noise seeded per batch, capturing the DiT's
cross-attention weights ``(S, L, B, heads, H, N)``: S captured Euler steps, L blocks, H action
tokens, N conditioning tokens (each tagged ``wrist``, ``gelsight``, ``evetac`` or ``extra``).

How one number per modality and step is made (:func:`modality_shares`):

1. Only the **executed action token** is kept (index 0 of the chunk: the action issued at that
   control step; ``action_token`` chooses another).
2. The weights are **averaged** (arithmetic mean) over heads, DiT blocks and the captured Euler
   steps (``capture="all"``: every integration step; ``"last"``: only the final one). The mean
   of softmax rows is still a distribution over the N tokens.
3. The mass of each modality is the **sum over its tokens**.
4. The 4 learnt ``extra`` tokens belong to no sensor: their mass is reported separately
   (``extra``, the raw share before renormalising) and the sensor masses are renormalised to
   sum to 1: ``share_m = mass_m / Σ_sensors mass``. A modality the run does not use gets 0.

``vision`` is the wrist camera (:data:`mitas_data.sensors.DISPLAY_NAMES`). Because a modality's mass
is summed over its tokens, a uniform attention gives each modality its share of the tokens (tiny
preset: 256 wrist, 192 GelSight, 192 Evetac tokens → 0.40 / 0.30 / 0.30), the baseline to read the
curves against.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mitas_data.errors import ConfigError, DataError
from mitas_data.functional.activation import PhaseConfig, Phases, contact_phases, frame_activation
from mitas_data.sensors import DISPLAY_NAMES, SENSORS

#: Report columns (display names, canonical order) and the sensor key behind each.
MODALITIES: tuple[str, ...] = tuple(DISPLAY_NAMES[s] for s in SENSORS)
SENSOR_OF: dict[str, str] = {DISPLAY_NAMES[s]: s for s in SENSORS}
_SLICE_NS = 10_000_000_000  # event frames decoded at once for the activation, ns


@dataclass(frozen=True, kw_only=True, slots=True)
class AttentionConfig:
    """How the policy is replayed and its attention reduced."""

    flow_steps: int = 10  # Euler integration steps per sampled chunk (the paper's K)
    capture: str = "all"  # average over "all" Euler steps, or only the "last"
    action_token: int = 0  # which action of the chunk counts as executed (0 = the first)
    batch_size: int = 16  # control steps per forward pass
    seed: int = 0  # seeds the flow noise of each batch
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.capture not in ("all", "last"):
            raise ConfigError(f"must be 'all' or 'last', got {self.capture!r}", field="capture")
        for name in ("flow_steps", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=name)
        if int(self.action_token) < 0:
            raise ConfigError(f"must be >= 0, got {self.action_token}", field="action_token")


def modality_shares(
    weights: NDArray[np.floating], modality: Sequence[str], *, action_token: int = 0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-sample attention shares of :data:`MODALITIES` and of the extra tokens.

    Args:
        weights: cross-attention (S, L, B, heads, H, N), or (S, L, B, heads, N) already at one
            action token.
        modality: the modality of each of the N tokens.
        action_token: the action token kept when ``weights`` has the H axis.

    Returns:
        ``shares`` (B, 3) summing to 1 over the sensors present (module docstring), and
        ``extra`` (B,), the raw mass on the extra tokens.
    """
    w = np.asarray(weights, np.float64)
    if w.ndim == 6:
        if not 0 <= action_token < w.shape[4]:
            raise ConfigError(
                f"must be in 0..{w.shape[4] - 1}, got {action_token}", field="action_token"
            )
        w = w[:, :, :, :, action_token, :]
    if w.ndim != 5 or w.shape[-1] != len(modality):
        raise DataError(
            f"attention weights have shape {w.shape}; expected (S, L, B, heads, [H,] "
            f"{len(modality)})"
        )
    mean = w.mean(axis=(0, 1, 3))  # (B, N): over Euler steps, blocks and heads
    tags = np.asarray(modality)
    mass = np.stack(
        [mean[:, tags == SENSOR_OF[m]].sum(axis=1) for m in MODALITIES], axis=1
    )  # (B, 3)
    extra = mean[:, tags == "extra"].sum(axis=1)
    total = mass.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        raise DataError("no attention mass on any sensor token")
    return mass / total, extra


@dataclass(frozen=True, slots=True)
class AttentionTrace:
    """Attention over one episode: one row per control step.

    Attributes:
        times_ns: control-step times (publish time of each action), int64 (N,).
        shares: (N, 3) attention shares of :data:`MODALITIES`, rows sum to 1.
        extra: (N,) raw share of the extra tokens (before renormalising).
        sensors: the sensors the policy used.
        activation_times_ns, activation: the Evetac activation series (full rate).
        phases: contact phases of the activation series; ``step_phase`` (N,) per step.
        activation_source: ``frames`` (L1 to the base image) or ``events`` (events per bin).
    """

    times_ns: NDArray[np.int64]
    shares: NDArray[np.float64]
    extra: NDArray[np.float64]
    sensors: tuple[str, ...]
    activation_times_ns: NDArray[np.int64]
    activation: NDArray[np.float32]
    activation_source: str
    phases: Phases
    step_phase: NDArray[np.int8]


def evetac_activation(
    path: Path, *, event_bin_ns: int = 5_000_000
) -> tuple[NDArray[np.int64], NDArray[np.float32], str]:
    """(times, activation, source) of an episode: L1 distance of each ``evetac_frames`` image to
    the base image, or, without frames, raw events per ``event_bin_ns`` bin; empty without
    Evetac."""
    from mitas_data.episode import EpisodeReader
    from mitas_data.functional.activation import event_counts, period_edges

    with EpisodeReader(path) as ep:
        frames = ep.streams.get("evetac_frames")
        if frames is not None and frames.count:
            times, act = [], []
            edges = period_edges(frames.first_ns, frames.last_ns + 1, _SLICE_NS)
            for lo, hi in itertools.pairwise(edges.tolist()):  # bounded memory
                t, f = ep.read_images("evetac_frames", start_ns=lo, end_ns=hi)
                times.append(t)
                act.append(frame_activation(f))
            return np.concatenate(times), np.concatenate(act), "frames"
        if ep.has("evetac") and ep.streams["evetac"].count:
            events = ep.read_events()
            info = ep.streams["evetac"]
            edges = period_edges(info.first_ns, info.last_ns + event_bin_ns, event_bin_ns)
            counts = event_counts(events["t"], edges).astype(np.float32)
            return edges[1:] - 1, counts, "events"
    return np.zeros(0, np.int64), np.zeros(0, np.float32), "none"


def replay_attention(
    run: str | Path,
    episode: str | Path,
    config: AttentionConfig | None = None,
    *,
    phase_config: PhaseConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> AttentionTrace:
    """Replay the policy of ``run`` over every control step of ``episode`` (module docstring)."""
    import torch

    from mitas_data.data.dataset import WindowDataset, to_model_batch
    from mitas_data.evaluation.runs import load_run
    from mitas_data.functional import latest_at_or_before
    from mitas_data.training.sampling import step_generator

    cfg = config or AttentionConfig()
    loaded = load_run(run, device=cfg.device)
    if cfg.action_token >= loaded.policy.config.horizon:
        raise ConfigError(
            f"must be < the horizon {loaded.policy.config.horizon}", field="action_token"
        )
    ds = WindowDataset(
        [Path(episode)], sensors=loaded.sensors, config=loaded.window, stats=loaded.stats
    )
    dev = torch.device(cfg.device)
    n = len(ds)
    times = np.zeros(n, np.int64)
    shares = np.zeros((n, len(MODALITIES)))
    extra = np.zeros(n)
    for b0 in range(0, n, cfg.batch_size):
        idx = list(range(b0, min(n, b0 + cfg.batch_size)))
        batch: dict[str, Any] = ds.batch(idx)
        obs = to_model_batch(batch, dev)
        with torch.inference_mode():
            _, cap = loaded.policy.sample_with_attention(
                obs,
                steps=cfg.flow_steps,
                generator=step_generator(cfg.seed, b0, 11),
                capture_steps=cfg.capture,
            )
            w = cap.weights[:, :, :, :, cfg.action_token, :].float().cpu().numpy()
        s, e = modality_shares(w, cap.modality)
        shares[b0 : b0 + len(idx)] = s
        extra[b0 : b0 + len(idx)] = e
        times[b0 : b0 + len(idx)] = batch["time_ns"].numpy()
        if progress:
            progress(b0 + len(idx), n)
    act_t, act, source = evetac_activation(Path(episode))
    phases = contact_phases(act_t, act, phase_config)
    if len(act_t):
        step_phase = phases.label[latest_at_or_before(act_t, times)]
    else:
        step_phase = np.zeros(n, np.int8)
    return AttentionTrace(
        times_ns=times,
        shares=shares,
        extra=extra,
        sensors=tuple(loaded.sensors),
        activation_times_ns=act_t,
        activation=act,
        activation_source=source,
        phases=phases,
        step_phase=step_phase.astype(np.int8),
    )
