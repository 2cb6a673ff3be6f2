"""Export a trained run as one ONNX graph: encoder, K Euler steps and de-normalisation inside.

The graph (format :data:`ONNX_FORMAT`, stored in the model's metadata) computes one plan::

    inputs   <sensor> float32 (1, *INPUT_SHAPES[sensor]) for each deployed sensor, in the
             model's units (wrist/gelsight frames in [0, 1], the Evetac stack in [-0.5, 0.5]:
             what mitas_data.data.live.ObservationBuffer.observation returns)
             noise    float32 (1, H, d_a): the flow's start x0 ~ N(0, I)
    outputs  chunk    float32 (1, H, d_a): the normalised chunk (what MitasPolicy.sample returns)
             actions  float32 (1, H, d_a): the chunk in physical units [m, m, m, rad]
                      (min-max de-normalisation with the run's action statistics)
             tokens.<sensor>  float32 (1, n_s, D): each sensor's tokens out of its stem and
                      embedding, before fusion (MiTaS encoders only): where a runtime may cut
                      the graph (``openvino-bf16`` runs the image stems up to here in float32)

One observation per call (batch 1, as on the robot): with every shape fixed, ONNX Runtime folds
the shape arithmetic away (measured: 1.34x faster than the same graph with a dynamic batch axis).
The K Euler steps (x <- x + v(x, k/K) / K) are unrolled, so K is fixed at export time; stem
centring, the mean prior and the inverse action companding (``ModelConfig.action_power``) are
part of the graph. Observation preprocessing (decoding,
resizing, event stacking over 16 frames) stays outside: it is the data layer's job on the robot
PC as in training. Metadata keys: ``mitas.format``, ``mitas.sensors``, ``mitas.flow_steps``,
``mitas.horizon``, ``mitas.action_dim``, ``mitas.window`` (WindowConfig JSON),
``mitas.action_stats`` (min/max JSON), ``mitas.model`` (label), ``mitas.source`` (the
checkpoint's name and SHA-256 of its weights), ``mitas.trained_tasks``,
``mitas.trained_revisions`` (the sim task revisions of the training episodes, JSON; absent for a
run that does not record them).

Float32 throughout. int8 weights were measured and left out: ONNX Runtime's weight-only int8
MatMul (MatMulNBits, 32 weights per scale) ran the paper's V+G+E plan 1.33x *slower* than
float32 on this AVX2 CPU (max |chunk difference| 1.1e-3), and int8 activations as well
(``quantize_dynamic``) moved the chunk by 6.5e-2, beyond the 1e-2 allowed (docs/deploy.md).

The head runs as ``DiTHead.integrate``: the keys/values of the conditioning tokens computed once
per plan, the time modulations folded into constants by ONNX Runtime (they depend on the fixed
Euler times only); it equals the reference path within float rounding.
:mod:`mitas_data.evaluation.onnx_policy` runs the graph without torch.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from mitas_data.errors import ConfigError, ExportError, OutputExistsError, UsageError
from mitas_data.evaluation.onnx_policy import ONNX_FORMAT, OnnxPolicy, token_output
from mitas_data.evaluation.runs import LoadedRun, load_run
from mitas_data.model.encoder import MitasEncoder
from mitas_data.model.flow import euler_times
from mitas_data.model.policy import MitasPolicy
from mitas_data.sensors import INPUT_SHAPES

OPSET = 17


class UnrolledPlan(nn.Module):
    """One plan as a graph: observations + x0 -> (normalised chunk, physical actions)."""

    times: Tensor  # buffers: the K Euler times, the action minimum and range (d_a,)
    lo: Tensor
    span: Tensor

    def __init__(self, policy: MitasPolicy, *, steps: int, lo: Tensor, hi: Tensor) -> None:
        super().__init__()
        self.policy = policy
        self.sensors = policy.config.sensors
        #: sensors whose tokens are graph outputs too (``tokens.<sensor>``): MiTaS encoders only
        self.token_sensors = self.sensors if isinstance(policy.encoder, MitasEncoder) else ()
        self.steps = steps
        self.register_buffer("times", euler_times(steps))
        self.register_buffer("lo", lo)
        self.register_buffer("span", hi - lo)  # as minmax_unnormalize: constant dims give lo

    def forward(self, *inputs: Tensor) -> tuple[Tensor, ...]:
        *obs_list, x = inputs  # one tensor per deployed sensor, then the noise (B, H, d_a)
        obs = dict(zip(self.sensors, obs_list, strict=True))
        encoder = self.policy.encoder
        tokens: list[Tensor] = []
        if isinstance(encoder, MitasEncoder):  # per-sensor tokens as outputs (cut points)
            tokens = [encoder.stem_tokens(obs, s) for s in self.token_sensors]  # (B, n_s, D)
            cond = encoder.fuse(tokens)  # (B, N, D)
        else:
            cond = encoder(obs, self.sensors)
        x = self.policy.head.integrate(x, cond, self.times)  # K Euler steps, (B, H, d_a)
        if self.policy.prior is not None:
            x = x + self.policy.prior(cond, self.sensors)
        x = self.policy.decode_chunk(x)  # ModelConfig.action_power's inverse (or identity)
        actions = (x + 1.0) * 0.5 * self.span + self.lo
        return (x, actions, *tokens)


@dataclass(frozen=True, slots=True)
class OnnxExport:
    """What ``export_onnx`` wrote: the file, its sensors, K and size in bytes."""

    path: Path
    sensors: tuple[str, ...]
    flow_steps: int
    bytes: int
    max_abs_diff: float  # against MitasPolicy.sample on one random observation (normalised)


def _weights_digest(loaded: LoadedRun) -> str:
    h = hashlib.sha256()
    for name, t in sorted(loaded.policy.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def export_onnx(
    run: str | Path,
    out: str | Path,
    *,
    flow_steps: int = 10,
    overwrite: bool = False,
) -> OnnxExport:
    """Write ``run``'s deployed policy to ``out`` (.onnx) and check it with ONNX Runtime.

    Nothing is left at ``out`` unless the whole export and its check succeeded: the graph is
    written to a temporary name beside it and renamed at the end.
    """
    out = Path(out)
    if flow_steps < 1:
        raise ConfigError(f"must be >= 1, got {flow_steps}", field="flow_steps")
    if out.suffix != ".onnx":
        raise UsageError("the output must end in .onnx", path=out)
    if out.exists() and not overwrite:
        raise OutputExistsError("exists", path=out, hint="pass --overwrite to replace it")
    loaded = load_run(run)  # refuses a missing or foreign checkpoint, nothing written yet
    stats = loaded.stats.action
    meta = {
        "mitas.window": json.dumps(loaded.window.to_dict()),
        "mitas.source": json.dumps(
            {"checkpoint": loaded.checkpoint.path.name, "sha256": _weights_digest(loaded)}
        ),
        "mitas.trained_tasks": json.dumps(loaded.trained_tasks),
    }
    if loaded.trained_revisions is not None:
        meta["mitas.trained_revisions"] = json.dumps(loaded.trained_revisions)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.part")
    try:
        diff = export_policy(
            loaded.policy,
            tmp,
            flow_steps=flow_steps,
            action_min=np.asarray(stats.min, np.float32),
            action_max=np.asarray(stats.max, np.float32),
            meta=meta,
        )
        if not diff < 1e-3:  # float32 throughout: rounding only
            raise ExportError(f"the exported graph differs from the policy by {diff:.2e}", path=out)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return OnnxExport(out, loaded.sensors, flow_steps, out.stat().st_size, diff)


def export_policy(
    policy: MitasPolicy,
    path: Path,
    *,
    flow_steps: int,
    action_min: NDArray[np.float32],
    action_max: NDArray[np.float32],
    meta: dict[str, str],
) -> float:
    """Write ``policy`` (deployed form, eval mode) as the graph above to ``path`` with the
    metadata ``meta`` added to the standard keys; return max |ONNX - torch| of the normalised
    chunk on one random observation."""
    policy = policy.eval()
    plan = UnrolledPlan(
        policy,
        steps=flow_steps,
        lo=torch.as_tensor(action_min),
        hi=torch.as_tensor(action_max),
    ).eval()
    cfg = policy.config
    g = torch.Generator().manual_seed(0)
    example = [torch.rand(1, *INPUT_SHAPES[s], generator=g) for s in plan.sensors]
    if "evetac" in plan.sensors:
        example[plan.sensors.index("evetac")] -= 0.5
    noise = torch.randn(1, cfg.horizon, cfg.action_dim, generator=g)
    names = [*plan.sensors, "noise"]
    with torch.no_grad(), warnings.catch_warnings():
        # the shape checks of the encoder are Python branches: traced as constants (the shapes
        # are fixed), and the runtime (OnnxPolicy) checks the shapes itself
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        # torch 2.9+ calls this TorchScript-based exporter legacy (the torch.export one is
        # the default); it traces the unrolled loop as needed here
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            plan,
            (*example, noise),
            str(path),
            input_names=names,
            output_names=["chunk", "actions", *map(token_output, plan.token_sensors)],
            opset_version=OPSET,
            dynamo=False,
        )
        want = policy.sample(
            dict(zip(plan.sensors, example, strict=True)), steps=flow_steps, noise=noise
        )
    _write_metadata(
        path,
        {
            "mitas.format": str(ONNX_FORMAT),
            "mitas.sensors": ",".join(cfg.sensors),
            "mitas.flow_steps": str(flow_steps),
            "mitas.horizon": str(cfg.horizon),
            "mitas.action_dim": str(cfg.action_dim),
            "mitas.action_stats": json.dumps(
                {"min": action_min.tolist(), "max": action_max.tolist()}
            ),
            "mitas.model": cfg.label(),
            **meta,
        },
    )
    got = OnnxPolicy(path).chunk(
        {s: x.numpy() for s, x in zip(plan.sensors, example, strict=True)}, noise.numpy()
    )
    return float(np.abs(got - want.numpy()).max())


def _write_metadata(path: Path, meta: dict[str, str]) -> None:
    import onnx

    model = onnx.load(str(path))
    del model.metadata_props[:]
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    model.producer_name = "mitas"
    onnx.save(model, str(path))
