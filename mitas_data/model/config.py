"""Model configuration: one frozen dataclass, named presets and sensor subsets.

The paper (MiTaS, appendix "Parameter Count and Inference") gives the head's exact size and the
perception encoder's size per variant, but not the stems' channel widths nor the fusion depth.
The head below reproduces the paper's 13,701,508 parameters exactly; the stem widths, fusion depth
and the baselines' layer widths were fitted (see ``bench/params.py``) so that every variant's
perception and total counts are within 0.3 % of the paper's table while keeping the layer pattern
the paper describes (three stride-2 stages + a final grid conv; 8 unimodal + 4 bottleneck-fusion
layers for Sparsh-X).

Sensors are named by their batch keys (:mod:`mitas_data.sensors`: ``wrist`` (V), ``gelsight``
(G), ``evetac`` (E)); the input shapes are :data:`mitas_data.sensors.INPUT_SHAPES`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Final, Literal

from mitas_data.errors import ConfigError
from mitas_data.sensors import SENSORS, parse_sensors, sensors_label

ModelKind = Literal["mitas", "sparsh-x", "vit", "vit-cnn"]
MODEL_KINDS: Final = ("mitas", "sparsh-x", "vit", "vit-cnn")

#: Token grid (rows, cols) per sensor.
TOKEN_GRIDS: Final = {"wrist": (16, 16), "gelsight": (12, 16), "evetac": (12, 16)}


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """Everything that fixes a policy's architecture. Defaults are the paper's MiTaS V+G+E."""

    model: ModelKind = "mitas"
    #: Sensors the *deployed* policy reads, canonical order (see ``parse_sensors``).
    sensors: tuple[str, ...] = ("wrist", "gelsight", "evetac")
    #: Co-training: Evetac is used in training only (half of each batch drops it); needs a
    #: V+G(-like) ``sensors`` without evetac. The model then also holds the Evetac branch.
    cotrain: bool = False
    #: Evetac dropout (sensor masking, not the paper's recipe): in training each sample goes
    #: without Evetac with this probability, through the V+G path of the same weights; the
    #: deployed policy reads all its sensors. Needs evetac in ``sensors``; 0 = off (the paper)
    evetac_dropout: float = 0.0

    # --- shared widths -------------------------------------------------------------------
    dim: int = 256  # token width D (encoder and head)
    heads: int = 8  # attention heads everywhere
    mlp_ratio: float = 4.0  # MLP hidden = mlp_ratio * D (fusion encoder and DiT blocks)

    # --- MiTaS perception ----------------------------------------------------------------
    #: channels of the three stride-2 conv stages per stem (fitted to the paper's counts)
    stem_widths: dict[str, tuple[int, int, int]] = field(
        default_factory=lambda: {
            "wrist": (48, 112, 416),
            "gelsight": (48, 64, 336),
            "evetac": (24, 40, 496),
        }
    )
    norm_groups: int = 8  # GroupNorm groups in the stems
    fusion_depth: int = 2  # pre-norm transformer layers over all sensor tokens
    extra_tokens: int = 4  # learned tokens per observation beyond the sensor grids
    # subtract each stem's running mean token map (see MitasEncoder): what is the same in every
    # observation (the fingers in the wrist view, the gel's rest state) carries no information;
    # uncentred, it grows until it drowns what differs (False: the layout before centring)
    centre_stems: bool = False
    centre_momentum: float = 0.05  # EMA weight of each training step's mean token map
    #: background-activity filter before the Evetac stem (stems.drop_isolated_events): event
    #: cells with no other event cell in their 3 x 3 x 3 neighbourhood (leak and shot noise)
    #: are zeroed, in training and deployment alike (False: the stack as windowed, the paper)
    evetac_denoise: bool = False

    # --- DiT head ------------------------------------------------------------------------
    depth: int = 10  # DiT blocks L
    horizon: int = 16  # action chunk H
    action_dim: int = 4  # d_a: [dx, dy, dz, dyaw], normalised to [-1, 1]
    time_dim: int = 128  # d_t: sinusoidal time embedding and its MLP output
    time_hidden: int = 512  # hidden width of the time MLP
    time_scale: float = 1000.0  # flow time t in [0, 1] is embedded as t * time_scale
    #: conditional mean prior (``mitas_data.model.prior``): the chunk is mu(C) + a flow-matched
    #: residual, mu regressed by MSE from the pooled tokens (False: the paper's plain flow head)
    mean_prior: bool = False
    prior_weight: float = 1.0  # weight of the prior's MSE beside the flow-matching loss
    #: the head models the companded chunk sign(a) |a|^action_power of the normalised chunk a,
    #: and ``sample`` returns the inverse (``mitas_data.model.flow.compand``). Below 1 it widens
    #: the small actions near the middle of [-1, 1] (fine motions near contact), so that a given
    #: error of the model costs fewer millimetres there (0.5: an error e at 0 becomes e^2);
    #: 1 = the chunk as it is (the paper)
    action_power: float = 1.0
    #: privileged auxiliary read-out, for sim data only (reported apart from the paper's
    #: behaviour cloning): the ``mitas.outcome`` quantities (``mitas_data.data.privileged``,
    #: e.g. ``in_hand_yaw_deg``) that a linear layer predicts from the mean conditioning token,
    #: standardised, its MSE weighted by ``grasp_weight`` beside the policy loss; sampling
    #: never uses it. () = none (the paper)
    grasp_targets: tuple[str, ...] = ()
    grasp_weight: float = 1.0

    # --- Sparsh-X / ViT baselines ----------------------------------------------------------
    sparsh_uni_depth: int = 8  # unimodal layers per modality
    sparsh_fusion_depth: int = 4  # bottleneck-fusion layers (per-modality weights, MBT style)
    sparsh_bottlenecks: int = 4  # shared bottleneck tokens
    sparsh_mlp_hidden: int = 216  # MLP hidden width of Sparsh-X layers (fitted)
    sparsh_evetac_width: int = 688  # Evetac tubelet (2x10x10) embedding width before time fold
    vit_depth: int = 8  # ViT: Sparsh-X vision tokenizer + this many layers
    vit_mlp_hidden: int = 432  # ViT MLP hidden width (fitted)
    patch: dict[str, int] = field(default_factory=lambda: {"wrist": 8, "gelsight": 10})

    def __post_init__(self) -> None:
        if self.model not in MODEL_KINDS:
            raise ConfigError(f"unknown model {self.model!r}; one of {MODEL_KINDS}", field="model")
        object.__setattr__(self, "sensors", parse_sensors(self.sensors))
        for name in ("dim", "heads", "depth", "horizon", "action_dim", "time_dim", "time_hidden"):
            if getattr(self, name) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=name)
        if self.dim % self.heads:
            raise ConfigError(f"dim {self.dim} not divisible by heads {self.heads}", field="dim")
        if self.time_dim % 2:
            raise ConfigError("must be even (sin/cos halves)", field="time_dim")
        if not 0.0 < self.centre_momentum <= 1.0:
            raise ConfigError("must be in (0, 1]", field="centre_momentum")
        if self.prior_weight < 0:
            raise ConfigError("must be >= 0", field="prior_weight")
        object.__setattr__(self, "grasp_targets", tuple(str(t) for t in self.grasp_targets))
        if len(set(self.grasp_targets)) != len(self.grasp_targets):
            raise ConfigError("names a quantity twice", field="grasp_targets")
        if self.grasp_weight < 0:
            raise ConfigError("must be >= 0", field="grasp_weight")
        if not 0.0 < self.action_power <= 1.0:
            raise ConfigError(f"must be in (0, 1], got {self.action_power}", field="action_power")
        if self.mlp_ratio <= 0:
            raise ConfigError("must be > 0", field="mlp_ratio")
        if self.fusion_depth < 0 or self.extra_tokens < 0:
            raise ConfigError("must be >= 0", field="fusion_depth/extra_tokens")
        if self.evetac_denoise and self.model != "mitas":
            raise ConfigError("only MiTaS's Evetac stem filters its events", field="evetac_denoise")
        if self.model in ("vit", "vit-cnn") and self.sensors != ("wrist",):
            raise ConfigError(f"{self.model} is vision only (sensors V)", field="sensors")
        if self.cotrain:
            if "evetac" in self.sensors:
                raise ConfigError(
                    "co-training deploys without Evetac; give sensors without E (e.g. V+G)",
                    field="cotrain",
                )
            if self.model not in ("mitas", "sparsh-x"):
                raise ConfigError("co-training needs a multi-sensor model", field="cotrain")
        if not 0.0 <= self.evetac_dropout < 1.0:
            raise ConfigError(
                f"must be in [0, 1), got {self.evetac_dropout}", field="evetac_dropout"
            )
        if self.evetac_dropout > 0 and "evetac" not in self.sensors:  # co-training: no Evetac
            raise ConfigError(
                "Evetac dropout needs a model deployed with Evetac (e.g. V+G+E)",
                field="evetac_dropout",
            )
        for key in self.model_sensors:
            if self.model in ("mitas", "vit-cnn"):
                widths = self.stem_widths.get(key)
                if widths is None or len(widths) != 3 or min(widths) < 1:
                    raise ConfigError(f"need 3 positive widths for {key}", field="stem_widths")
                if any(w % self.norm_groups for w in widths):
                    raise ConfigError(
                        f"{key} widths {widths} not divisible by norm_groups {self.norm_groups}",
                        field="stem_widths",
                    )
        for name in ("sparsh_uni_depth", "sparsh_fusion_depth", "sparsh_bottlenecks", "vit_depth"):
            if getattr(self, name) < 0:
                raise ConfigError("must be >= 0", field=name)
        for name in ("sparsh_mlp_hidden", "sparsh_evetac_width", "vit_mlp_hidden"):
            if getattr(self, name) < 1:
                raise ConfigError("must be >= 1", field=name)

    @property
    def model_sensors(self) -> tuple[str, ...]:
        """Sensors the model holds branches for (deployed sensors + Evetac when co-training)."""
        if self.cotrain:
            return tuple(s for s in SENSORS if s in (*self.sensors, "evetac"))
        return self.sensors

    @property
    def mlp_hidden(self) -> int:
        return round(self.dim * self.mlp_ratio)

    def tokens_per_obs(self, sensors: tuple[str, ...] | None = None) -> int:
        """Conditioning tokens the head sees for one observation with ``sensors``."""
        sensors = self.sensors if sensors is None else sensors
        grid = sum(TOKEN_GRIDS[s][0] * TOKEN_GRIDS[s][1] for s in sensors)
        if self.model == "sparsh-x":
            return grid
        return grid + self.extra_tokens

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists); ``from_dict`` inverts it."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, dict):
                v = {k: list(x) if isinstance(x, tuple) else x for k, x in v.items()}
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """Rebuild a config written by ``to_dict``; unknown keys are a ``ConfigError``."""
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise ConfigError("unknown model config key", field=str(key))
        kw = dict(data)
        if "sensors" in kw:
            kw["sensors"] = tuple(kw["sensors"])
        if "stem_widths" in kw:
            kw["stem_widths"] = {k: tuple(v) for k, v in kw["stem_widths"].items()}
        if "patch" in kw:
            kw["patch"] = dict(kw["patch"])
        return cls(**kw)

    def label(self) -> str:
        """E.g. ``mitas V+G co-train``."""
        drop = f" E-dropout {self.evetac_dropout:g}" if self.evetac_dropout > 0 else ""
        return f"{self.model} {sensors_label(self.sensors)}" + (
            " co-train" if self.cotrain else drop
        )


def preset(
    name: str, *, sensors: str | tuple[str, ...] | None = None, cotrain: bool = False
) -> ModelConfig:
    """A named configuration.

    ``mitas`` (paper sizes; default V+G+E), ``tiny`` (MiTaS layout, small widths, trains on a
    CPU in minutes; default V+G+E), ``sparsh-x`` (default V+G+E), ``vit`` and ``vit-cnn`` (V).
    """
    if name == "tiny":
        base = ModelConfig(
            model="mitas",
            sensors=("wrist", "gelsight", "evetac") if sensors is None else parse_sensors(sensors),
            cotrain=cotrain,
            dim=64,
            heads=4,
            stem_widths={"wrist": (8, 16, 32), "gelsight": (8, 16, 32), "evetac": (4, 8, 16)},
            norm_groups=4,
            # no fusion layers: full attention over 644 tokens would double the step time; the
            # head's cross-attention still sees every sensor's tokens
            fusion_depth=0,
            depth=3,
            time_dim=32,
            time_hidden=64,
            centre_stems=True,
        )
        return base
    if name not in MODEL_KINDS:
        raise ConfigError(
            f"unknown preset {name!r}",
            field="preset",
            hint=f"one of tiny, {', '.join(MODEL_KINDS)}",
        )
    default = ("wrist",) if name in ("vit", "vit-cnn") else ("wrist", "gelsight", "evetac")
    return ModelConfig(
        model=name,  # type: ignore[arg-type]
        sensors=default if sensors is None else parse_sensors(sensors),
        cotrain=cotrain,
        centre_stems=name in ("mitas", "vit-cnn"),
    )


def with_sensors(config: ModelConfig, sensors: tuple[str, ...], *, cotrain: bool) -> ModelConfig:
    """Same architecture, other sensor subset (used to build the deployed form)."""
    return replace(config, sensors=sensors, cotrain=cotrain)
