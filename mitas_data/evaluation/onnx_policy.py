"""Run a policy exported by ``mitas export onnx`` with ONNX Runtime, without torch.

    from mitas_data.evaluation.onnx_policy import OnnxPolicy
    policy = OnnxPolicy("policy.onnx")
    actions = policy.plan(obs, seed=0)   # (H, 4) [m, m, m, rad] for one observation

``obs`` maps each of ``policy.sensors`` to one float32 observation of
:data:`mitas_data.sensors.INPUT_SHAPES` (with or without a leading batch axis of 1), as
:class:`mitas_data.data.live.ObservationBuffer` builds it. The graph's layout is documented in
:mod:`mitas_data.evaluation.onnx_export`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mitas_data.data.windows import WindowConfig
from mitas_data.errors import ConfigError, DataError, ExportError
from mitas_data.sensors import INPUT_SHAPES

#: version of the exported graph's inputs, outputs and metadata (see
#: :mod:`mitas_data.evaluation.onnx_export`, which writes it); newer files are refused
ONNX_FORMAT = 1


class OnnxPolicy:
    """An exported plan: sensors, K, horizon, window parameters and action statistics from the
    file's metadata; ``chunk`` (normalised) and ``plan`` (physical) run it."""

    def __init__(self, path: str | Path, *, threads: int | None = None) -> None:
        try:
            import onnxruntime as ort
        except ImportError as err:  # pragma: no cover - depends on the install
            raise ExportError(
                "onnxruntime is not installed", path=path, hint="pip install 'mitas[deploy]'"
            ) from err
        self.path = Path(path)
        if not self.path.is_file():
            raise ExportError("no such exported policy", path=self.path)
        opts = ort.SessionOptions()
        if threads is not None:
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                str(self.path), opts, providers=["CPUExecutionProvider"]
            )
        except Exception as err:  # onnxruntime raises its own exception types
            raise ExportError(f"not an ONNX model: {str(err).splitlines()[0]}", path=path) from err
        meta: dict[str, str] = self.session.get_modelmeta().custom_metadata_map
        if "mitas.format" not in meta:
            raise ExportError("not a policy exported by mitas (no mitas metadata)", path=path)
        if int(meta["mitas.format"]) > ONNX_FORMAT:
            raise ExportError(
                f"exported policy format {meta['mitas.format']} is newer than this mitas "
                f"reads ({ONNX_FORMAT})",
                path=path,
                hint="upgrade mitas",
            )
        self.meta = meta
        self.sensors: tuple[str, ...] = tuple(meta["mitas.sensors"].split(","))
        self.flow_steps = int(meta["mitas.flow_steps"])
        self.horizon = int(meta["mitas.horizon"])
        self.action_dim = int(meta["mitas.action_dim"])
        self.window = WindowConfig.from_dict(json.loads(meta["mitas.window"]))
        stats = json.loads(meta["mitas.action_stats"])
        self.action_min = np.asarray(stats["min"], np.float32)
        self.action_max = np.asarray(stats["max"], np.float32)
        self.trained_tasks: list[str] = json.loads(meta.get("mitas.trained_tasks", "[]"))
        self.label = meta.get("mitas.model", "")

    def _feeds(self, obs: Mapping[str, Any], noise: NDArray[np.float32]) -> dict[str, Any]:
        unknown = sorted(set(obs) - set(self.sensors))
        if unknown:
            raise DataError(
                f"{self.path.name} takes {', '.join(self.sensors)}; got {', '.join(unknown)} too",
                stream=unknown[0],
            )
        feeds: dict[str, Any] = {}
        for s in self.sensors:
            x = obs.get(s)
            if x is None:
                raise DataError(f"{self.path.name} needs a {s!r} observation", stream=s)
            a = np.asarray(x, dtype=np.float32)
            if a.shape == INPUT_SHAPES[s]:
                a = a[None]
            if a.shape[1:] != INPUT_SHAPES[s]:
                raise DataError(
                    f"{s} has shape {a.shape}, {self.path.name} takes "
                    f"({', '.join(map(str, ('B', *INPUT_SHAPES[s])))})",
                    stream=s,
                )
            if a.shape[0] != 1:
                raise DataError(
                    f"{s} holds {a.shape[0]} observations; {self.path.name} takes one per call",
                    stream=s,
                )
            feeds[s] = np.ascontiguousarray(a)
        n = np.asarray(noise, np.float32)
        if n.shape != (1, self.horizon, self.action_dim):
            raise DataError(
                f"noise has shape {n.shape}, expected (1, {self.horizon}, {self.action_dim})",
                stream="noise",
            )
        feeds["noise"] = np.ascontiguousarray(n)
        return feeds

    def run(
        self, obs: Mapping[str, Any], noise: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """(normalised chunk, physical actions), each (1, H, d_a), from ``noise`` (1, H, d_a)."""
        chunk, actions = self.session.run(["chunk", "actions"], self._feeds(obs, noise))
        return np.asarray(chunk), np.asarray(actions)

    def chunk(self, obs: Mapping[str, Any], noise: NDArray[np.float32]) -> NDArray[np.float32]:
        """The normalised chunk (1, H, d_a), as ``MitasPolicy.sample`` returns it."""
        return self.run(obs, noise)[0]

    def noise(self, seed: int, index: int = 0) -> NDArray[np.float32]:
        """Start noise x0 (1, H, d_a) ~ N(0, I), a pure function of (seed, index)."""
        rng = np.random.default_rng([seed, index])
        return rng.standard_normal((1, self.horizon, self.action_dim)).astype(np.float32)

    def plan(
        self,
        obs: Mapping[str, Any],
        *,
        seed: int = 0,
        index: int = 0,
        flow_steps: int | None = None,
    ) -> NDArray[np.float64]:
        """Physical actions (H, d_a) [m, m, m, rad] for one observation; the start noise is
        drawn from (seed, index). ``flow_steps`` must be the K the file was exported with."""
        if flow_steps is not None and flow_steps != self.flow_steps:
            raise ConfigError(
                f"{self.path.name} was exported with K = {self.flow_steps} Euler steps, "
                f"not {flow_steps}",
                field="flow_steps",
                hint="export again with --flow-steps",
            )
        _, actions = self.run(obs, self.noise(seed, index))
        return actions[0].astype(np.float64)
