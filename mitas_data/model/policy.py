"""The whole policy: perception encoder + DiT flow-matching head.

Batch interface (from windowing): float32 tensors ``wrist`` (B, 6, 128, 128) in [0, 1],
``gelsight`` (B, 6, 120, 160) in [0, 1], ``evetac`` (B, 1, 16, 120, 160) in [-0.5, 0.5],
``action`` (B, 16, 4) in [-1, 1], ``action_mask`` (B, 16) bool, True = real step. Only the keys of
the sensors in use are read.

Co-training (``config.cotrain``, paper Sec. "Multi-Tactile Co-Training"): in ``loss`` half of
each batch (:func:`cotrain_split`: ``B // 2`` samples, one more with probability ½ when ``B`` is
odd, so a batch of 1 sees Evetac half of the time) is encoded *without* Evetac, i.e. through
exactly the deployed V+G path (no Evetac stem, no Evetac tokens); the other half with all
sensors. Predictions of both halves are put back in batch order and one masked MSE
is taken over the whole batch. ``deployed()`` returns the V+G policy without the Evetac branch;
it computes exactly what the co-trained model computes when run without Evetac.

Evetac dropout (``config.evetac_dropout`` p > 0, a V+G+E model; sensor masking, not the paper's
recipe): ``loss`` encodes each sample without Evetac with probability p, the same way, and the
policy is deployed with all its sensors.

Mean prior (``config.mean_prior``, :mod:`mitas_data.model.prior`): the chunk is ``mu(C) + r``;
``loss`` adds the prior's masked MSE (``config.prior_weight``) to the flow-matching loss of the
residual ``r = x1 - mu(C)`` (``mu`` detached there), and ``sample`` adds ``mu(C)`` to the
integrated residual.

Action companding (``config.action_power`` p < 1): the head and the prior model
``x1 = sign(a) |a|^p`` of the normalised chunk ``a``; ``sample`` returns ``decode_chunk(x)``,
the normalised chunk again.

Grasp read-out (``config.grasp_targets``, privileged, sim data only): a linear layer predicts
the batch's ``grasp`` (B, k) — the episode's standardised in-hand pose, which the trainer adds
from the ``mitas.outcome`` records — from the mean conditioning token, and ``loss`` adds its MSE
(``config.grasp_weight``). It shapes what the encoder keeps; ``sample`` never uses it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mitas_data.errors import ConfigError, DataError
from mitas_data.model.baselines import SparshEncoder, VitEncoder
from mitas_data.model.config import ModelConfig, with_sensors
from mitas_data.model.dit import DiTHead
from mitas_data.model.encoder import MitasEncoder
from mitas_data.model.flow import compand, euler_integrate, euler_times, flow_pair, masked_mse
from mitas_data.model.prior import MeanPrior


@dataclass(frozen=True)
class AttentionCapture:
    """Cross-attention of the action tokens to the conditioning tokens.

    Attributes:
        weights: (S, L, B, heads, H, N) softmax weights for S captured Euler steps, L DiT blocks,
            H action tokens and N conditioning tokens; they sum to 1 over N.
        steps: the Euler step index of each of the S captured steps.
        modality: modality of each of the N tokens (``wrist``, ``gelsight``, ``evetac``, ``extra``).
    """

    weights: Tensor
    steps: tuple[int, ...]
    modality: tuple[str, ...]

    def per_modality(self) -> dict[str, Tensor]:
        """Attention mass per modality: name -> (S, L, B, heads, H)."""
        names = list(dict.fromkeys(self.modality))
        idx = torch.tensor([names.index(m) for m in self.modality], device=self.weights.device)
        return {n: self.weights[..., idx == i].sum(-1) for i, n in enumerate(names)}


def cotrain_split(batch_size: int, *, generator: torch.Generator | None = None) -> Tensor:
    """Which samples of a co-training batch go without Evetac: bool (batch_size,), True for
    ``batch_size // 2`` random positions, plus one more with probability ½ when ``batch_size``
    is odd. Drawn on the CPU from ``generator``."""
    order = torch.randperm(batch_size, generator=generator)
    extra = int(batch_size % 2 == 1 and bool(torch.rand(1, generator=generator) < 0.5))
    drop = torch.zeros(batch_size, dtype=torch.bool)
    drop[order[: batch_size // 2 + extra]] = True
    return drop


def evetac_drop(
    batch_size: int, config: ModelConfig, *, generator: torch.Generator | None = None
) -> Tensor:
    """Which samples of a training batch go without Evetac, bool (batch_size,): the co-training
    half (:func:`cotrain_split`), or each sample with probability ``config.evetac_dropout``;
    all False for other models. Drawn on the CPU from ``generator``."""
    if config.cotrain:
        return cotrain_split(batch_size, generator=generator)
    if config.evetac_dropout > 0:
        return torch.rand(batch_size, generator=generator) < config.evetac_dropout
    return torch.zeros(batch_size, dtype=torch.bool)


class MitasPolicy(nn.Module):
    """Encoder + DiT head; built by ``build_model(config)``."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        encoder: MitasEncoder | VitEncoder | SparshEncoder
        if config.model in ("mitas", "vit-cnn"):
            encoder = MitasEncoder(config)
        elif config.model == "vit":
            encoder = VitEncoder(config)
        else:
            encoder = SparshEncoder(config)
        self.encoder = encoder
        self.head = DiTHead(
            dim=config.dim,
            heads=config.heads,
            hidden=config.mlp_hidden,
            depth=config.depth,
            horizon=config.horizon,
            action_dim=config.action_dim,
            time_dim=config.time_dim,
            time_hidden=config.time_hidden,
            time_scale=config.time_scale,
        )
        # conditional mean prior (config.mean_prior): chunk = prior(C) + flow-matched residual
        self.prior = (
            MeanPrior(config.model_sensors, config.dim, config.horizon, config.action_dim)
            if config.mean_prior
            else None
        )
        # privileged grasp read-out (config.grasp_targets): mean token -> standardised pose
        self.readout = (
            nn.Linear(config.dim, len(config.grasp_targets)) if config.grasp_targets else None
        )

    # --- bookkeeping -----------------------------------------------------------------------
    def update_statistics(self, *, rate: float = 1.0) -> None:
        """After each optimiser step: fold the step's stem outputs into the encoder's running
        means, their momentum scaled by ``rate`` (a no-op for models without stem centring)."""
        if isinstance(self.encoder, MitasEncoder):
            self.encoder.update_centres(rate=rate)

    def count_parameters(self) -> dict[str, int]:
        """Trainable parameters: ``perception`` (encoder), ``head`` and ``total``."""
        perc = sum(p.numel() for p in self.encoder.parameters() if p.requires_grad)
        head = sum(p.numel() for p in self._head_parameters() if p.requires_grad)
        return {"perception": perc, "head": head, "total": perc + head}

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """``encoder`` and ``head`` parameters (the paper trains them at 1e-5 and 1e-4); the
        mean prior, when there is one, counts as head."""
        return {"encoder": list(self.encoder.parameters()), "head": self._head_parameters()}

    def _head_parameters(self) -> list[nn.Parameter]:
        params = list(self.head.parameters())
        for extra in (self.prior, self.readout):
            params += list(extra.parameters()) if extra is not None else []
        return params

    def _sensors(self, sensors: tuple[str, ...] | None) -> tuple[str, ...]:
        if sensors is None:
            return self.config.sensors
        missing = [s for s in sensors if s not in self.encoder.sensors]
        if missing:
            raise ConfigError(f"model has no branch for {missing}", field="sensors")
        return tuple(s for s in self.encoder.sensors if s in sensors)

    def token_modalities(self, sensors: tuple[str, ...] | None = None) -> tuple[str, ...]:
        """Modality of each conditioning token for ``sensors`` (default: deployed sensors)."""
        return self.encoder.token_modalities(self._sensors(sensors))

    # --- training --------------------------------------------------------------------------
    def encode(self, obs: Mapping[str, Tensor], sensors: tuple[str, ...] | None = None) -> Tensor:
        """Conditioning tokens (B, N, D) from ``sensors`` (default: the deployed sensors)."""
        return self.encoder(obs, self._sensors(sensors))

    def loss(
        self,
        batch: Mapping[str, Tensor],
        *,
        generator: torch.Generator | None = None,
        sensors: tuple[str, ...] | None = None,
        noise: Tensor | None = None,
        t: Tensor | None = None,
        drop_evetac: Tensor | None = None,
    ) -> Tensor:
        """Masked flow-matching loss of one batch (scalar), plus the grasp read-out's MSE when
        the model has one and the batch holds ``grasp`` (B, k).

        ``sensors`` forces one sensor subset for every sample; otherwise a co-trained model (or
        one with Evetac dropout) drops Evetac for some samples (``drop_evetac``, bool (B,),
        True = without Evetac; default :func:`evetac_drop` from ``generator``) and other models
        use their deployed sensors.
        ``noise`` (B, H, d_a) and ``t`` (B,) replace the draws from ``generator``. The trainer
        passes per-sample draws and its global batch's split, so that a batch split across
        processes sees the same draws as a whole one.
        """
        x1 = batch.get("action")
        if x1 is None:
            raise DataError("batch lacks 'action'", stream="action")
        cfg = self.config
        if tuple(x1.shape[1:]) != (cfg.horizon, cfg.action_dim):
            raise DataError(
                f"action has shape {tuple(x1.shape)}, "
                f"expected (B, {cfg.horizon}, {cfg.action_dim})",
                stream="action",
            )
        x1 = compand(x1, cfg.action_power)  # the chunk the head models (config.action_power)
        b = x1.shape[0]
        dev = x1.device
        gdev = generator.device if generator is not None else dev  # a CPU generator draws on CPU
        x0 = (
            torch.randn(x1.shape, generator=generator, device=gdev, dtype=x1.dtype).to(dev)
            if noise is None
            else noise.to(dev, x1.dtype)
        )
        if t is None:
            t = torch.rand(b, generator=generator, device=gdev, dtype=x1.dtype).to(dev)
        if x0.shape != x1.shape or t.shape != (b,):
            raise DataError(f"noise {tuple(x0.shape)} / t {tuple(t.shape)} do not fit the batch")
        t = t.to(dev, x1.dtype)
        xt, u = flow_pair(x1, x0, t)
        if sensors is None and (cfg.cotrain or cfg.evetac_dropout > 0):
            drop = evetac_drop(b, cfg, generator=generator) if drop_evetac is None else drop_evetac
            if tuple(drop.shape) != (b,):
                raise DataError(f"drop_evetac {tuple(drop.shape)} does not fit the batch ({b},)")
            drop = drop.to(device="cpu", dtype=torch.bool)
            pred = torch.empty_like(x1)
            mu = torch.zeros_like(x1)
            pooled = x1.new_empty(b, cfg.dim)
            with_e = self.encoder.sensors
            without_e = tuple(s for s in with_e if s != "evetac")
            for rows, group_sensors in ((drop, without_e), (~drop, with_e)):
                idx = rows.nonzero().squeeze(1).to(dev)
                if idx.numel() == 0:
                    continue
                obs = {k: v[idx] for k, v in batch.items() if k in group_sensors}
                cond = self.encode(obs, group_sensors)
                pooled[idx] = cond.mean(1)
                if self.prior is not None:
                    mu[idx] = self.prior(cond, group_sensors)
                pred[idx] = self.head(self._residual(xt[idx], t[idx], mu[idx]), t[idx], cond)
        else:
            sensors = cfg.sensors if sensors is None else sensors
            cond = self.encode(batch, sensors)
            mu = self.prior(cond, sensors) if self.prior is not None else torch.zeros_like(x1)
            pred = self.head(self._residual(xt, t, mu), t, cond)
            pooled = cond.mean(1)
        mask = batch.get("action_mask")
        if self.prior is None:
            loss = masked_mse(pred, u, mask)
        else:  # the flow matches the residual x1 - mu (mu detached: its own MSE trains it)
            loss = masked_mse(pred, u - mu.detach(), mask) + cfg.prior_weight * masked_mse(
                mu, x1, mask
            )
        grasp = batch.get("grasp")
        if self.readout is None or grasp is None:
            return loss
        if tuple(grasp.shape) != (b, len(cfg.grasp_targets)):
            raise DataError(
                f"grasp has shape {tuple(grasp.shape)}, expected ({b}, {len(cfg.grasp_targets)})",
                stream="grasp",
            )
        return loss + cfg.grasp_weight * F.mse_loss(self.readout(pooled), grasp.to(pooled.dtype))

    @staticmethod
    def _residual(xt: Tensor, t: Tensor, mu: Tensor) -> Tensor:
        """x_t of the residual path: x_t = t*x1 + (1-t)*x0 -> t*(x1 - mu) + (1-t)*x0."""
        return xt - t.view(-1, 1, 1) * mu.detach()

    # --- inference -------------------------------------------------------------------------
    def start_noise(
        self, batch: int, device: torch.device, generator: torch.Generator | None
    ) -> Tensor:
        """The flow's start x0 ~ N(0, I), (batch, H, d_a) on ``device``, drawn from
        ``generator`` on its own device: what ``sample`` starts from when given no noise."""
        shape = (batch, self.config.horizon, self.config.action_dim)
        gdev = generator.device if generator is not None else device
        return torch.randn(shape, generator=generator, device=gdev).to(device)

    @torch.no_grad()
    def sample(
        self,
        obs: Mapping[str, Tensor],
        *,
        steps: int = 10,
        generator: torch.Generator | None = None,
        noise: Tensor | None = None,
        cached: bool = True,
        sensors: tuple[str, ...] | None = None,
    ) -> Tensor:
        """Normalised action chunk (B, H, d_a) by ``steps`` Euler steps from noise.

        ``cached`` (default) computes the conditioning keys/values and the time modulations once;
        ``cached=False`` is the plain reference path (same result within float rounding).
        """
        return self._sample(obs, steps, generator, noise, cached, sensors, None)[0]

    @torch.no_grad()
    def sample_with_attention(
        self,
        obs: Mapping[str, Tensor],
        *,
        steps: int = 10,
        generator: torch.Generator | None = None,
        noise: Tensor | None = None,
        capture_steps: str = "last",
        sensors: tuple[str, ...] | None = None,
    ) -> tuple[Tensor, AttentionCapture]:
        """Like ``sample`` and also the cross-attention weights of ``capture_steps``
        (``"last"`` Euler step or ``"all"``)."""
        if capture_steps not in ("last", "all"):
            raise ConfigError("must be 'last' or 'all'", field="capture_steps")
        which = tuple(range(steps)) if capture_steps == "all" else (steps - 1,)
        return self._sample(obs, steps, generator, noise, True, sensors, which)  # type: ignore[return-value]

    def _sample(
        self,
        obs: Mapping[str, Tensor],
        steps: int,
        generator: torch.Generator | None,
        noise: Tensor | None,
        cached: bool,
        sensors: tuple[str, ...] | None,
        capture_at: tuple[int, ...] | None,
    ) -> tuple[Tensor, AttentionCapture | None]:
        sensors = self._sensors(sensors)
        cond = self.encoder(obs, sensors)
        x0 = self.start_noise(cond.shape[0], cond.device, generator) if noise is None else noise
        captured: list[list[Tensor]] = []

        def capture_list(step: int) -> list[Tensor] | None:
            if capture_at is None or step not in capture_at:
                return None
            captured.append([])
            return captured[-1]

        if cached:
            cache = self.head.prepare(cond, euler_times(steps, device=cond.device))

            def velocity(x: Tensor, t: Tensor, step: int) -> Tensor:
                return self.head.forward_cached(x, step, cache, capture_list(step))

        else:

            def velocity(x: Tensor, t: Tensor, step: int) -> Tensor:
                return self.head(x, t, cond, capture_list(step))

        actions = euler_integrate(velocity, x0, steps)
        if self.prior is not None:
            actions = actions + self.prior(cond, sensors)
        actions = self.decode_chunk(actions)
        if capture_at is None:
            return actions, None
        weights = torch.stack([torch.stack(layers) for layers in captured])
        return actions, AttentionCapture(
            weights, capture_at, self.encoder.token_modalities(sensors)
        )

    def decode_chunk(self, x: Tensor) -> Tensor:
        """The normalised chunk from what the head models (inverse of ``config.action_power``'s
        companding; the identity at power 1)."""
        return compand(x, 1.0 / self.config.action_power)

    # --- deployment ------------------------------------------------------------------------
    def deployed(self) -> MitasPolicy:
        """The policy as deployed: for a co-trained model, a copy without the Evetac branch."""
        cfg = with_sensors(self.config, self.config.sensors, cotrain=False)
        out = MitasPolicy(cfg)
        own = self.state_dict()
        out.load_state_dict({k: own[k] for k in out.state_dict()}, strict=True)
        return out.train(self.training)
