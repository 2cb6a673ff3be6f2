"""Run a policy exported by ``mitas export onnx`` without torch, in ONNX Runtime or OpenVINO.

    from mitas_data.evaluation.onnx_policy import OnnxPolicy
    policy = OnnxPolicy("policy.onnx")                           # ONNX Runtime, float32
    policy = OnnxPolicy("policy.onnx", runtime="openvino-bf16")  # OpenVINO, bfloat16 compute
    actions = policy.plan(obs, seed=0)   # (H, 4) [m, m, m, rad] for one observation

``obs`` maps each of ``policy.sensors`` to one float32 observation of
:data:`mitas_data.sensors.INPUT_SHAPES` (with or without a leading batch axis of 1), as
:class:`mitas_data.data.live.ObservationBuffer` builds it. The graph's layout is documented in
:mod:`mitas_data.evaluation.onnx_export`.

Runtimes (:data:`RUNTIMES`), all reading the same file:

* ``onnxruntime`` (default): float32, equal to the PyTorch reference within float rounding;
* ``openvino``: OpenVINO's CPU plugin in float32 (same accuracy);
* ``openvino-bf16``: OpenVINO computing convolutions and matrix products in bfloat16 where the
  CPU has native bf16 instructions (AVX-512 BF16 or AMX; elsewhere it warns and runs float32:
  :func:`native_bf16`, :attr:`OnnxPolicy.bf16`), except the
  wrist and GelSight stems (:data:`F32_STEMS`), which run in float32 up to the graph's
  ``tokens.<sensor>`` outputs: the graph is cut there into two compiled models. Measured on the
  2-core development CPU (AVX-512 BF16): paper-size V+G+E, K = 10, faster than ONNX Runtime
  float32 by the factor in docs/deploy.md, chunks within 1e-2 of the float32 reference.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable, Mapping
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

#: the runtimes an exported policy runs in (see the module docstring)
RUNTIMES = ("onnxruntime", "openvino", "openvino-bf16")


def token_output(sensor: str) -> str:
    """Name of the graph output holding ``sensor``'s tokens before fusion (MiTaS encoders)."""
    return f"tokens.{sensor}"


#: one call of a loaded graph: input name -> array  ->  (chunk, actions)
RunFn = Callable[[dict[str, Any]], tuple[NDArray[np.float32], NDArray[np.float32]]]


def _runtime_module(name: str, path: Path | None = None) -> Any:
    """Import a runtime (``onnxruntime``, ``openvino``); missing: an ExportError naming it."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ExportError(
            f"{name} is not installed", path=path, hint="pip install 'mitas[deploy]'"
        ) from err


def _onnxruntime(path: Path, threads: int | None) -> tuple[RunFn, dict[str, str]]:
    ort = _runtime_module("onnxruntime", path)
    opts = ort.SessionOptions()
    if threads is not None:
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    try:
        session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own exception types
        raise ExportError(f"not an ONNX model: {str(err).splitlines()[0]}", path=path) from err

    def run(feeds: dict[str, Any]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        chunk, actions = session.run(["chunk", "actions"], feeds)
        return np.asarray(chunk), np.asarray(actions)

    return run, dict(session.get_modelmeta().custom_metadata_map)


#: sensors whose stems ``openvino-bf16`` keeps in float32: their grasp and pose signal is a
#: small deviation on a large common image, which bfloat16's 8-bit mantissa rounds away
#: (measured on a trained tiny V+G+E over 32 recorded windows, K = 10: the whole graph in bf16
#: moves the chunk by up to 5.1e-2, these two stems in float32 and the rest in bf16 by 6.1e-3)
F32_STEMS = ("wrist", "gelsight")


def native_bf16(core: Any = None) -> bool:
    """Whether OpenVINO's CPU plugin computes bfloat16 natively on this CPU (AVX-512 BF16 or
    AMX); without it ``openvino-bf16`` runs float32. ``core``: an ``openvino.Core`` to ask."""
    if core is None:
        core = _runtime_module("openvino").Core()
    return "BF16" in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")


def _openvino(path: Path, threads: int | None, *, bf16: bool) -> tuple[RunFn, dict[str, str], bool]:
    ov = _runtime_module("openvino", path)
    core = ov.Core()
    try:
        model = core.read_model(str(path))
    except Exception as err:  # OpenVINO raises its own exception types
        raise ExportError(f"not an ONNX model: {str(err).splitlines()[0]}", path=path) from err
    rt = model.get_rt_info()  # the ONNX file's metadata_props, under "framework" (no .get)
    framework: dict[str, Any] = dict(rt["framework"]) if "framework" in rt else {}
    meta = {k: v.astype(str) for k, v in framework.items()}
    outputs = {name for o in model.outputs for name in o.get_names()}
    cut = [s for s in F32_STEMS if token_output(s) in outputs]

    def compile_(m: Any, precision: str) -> Any:
        config: dict[str, Any] = {
            "INFERENCE_PRECISION_HINT": precision,
            "PERFORMANCE_HINT": "LATENCY",
            "NUM_STREAMS": 1,
        }
        if threads is not None:
            config["INFERENCE_NUM_THREADS"] = threads
        try:
            return core.compile_model(m, "CPU", config)
        except Exception as err:
            msg = str(err).splitlines()[0]
            raise ExportError(f"OpenVINO cannot compile it: {msg}", path=path) from err

    if bf16 and not native_bf16(core):
        warnings.warn(
            "this CPU has no native bfloat16 (OpenVINO's CPU capabilities: "
            f"{', '.join(core.get_property('CPU', 'OPTIMIZATION_CAPABILITIES'))}): running "
            f"{path.name} in float32",
            stacklevel=3,
        )
        bf16 = False
    elif bf16 and not cut:
        warnings.warn(
            f"{path.name} has no image-stem token outputs (a baseline model, or exported "
            "by an older mitas): running it in float32",
            stacklevel=3,
        )
        bf16 = False
    if not bf16:
        whole = compile_(model, "f32")
        request = whole.create_infer_request()
        out_chunk, out_actions = whole.output("chunk"), whole.output("actions")

        def run(feeds: dict[str, Any]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
            res = request.infer(feeds)
            return np.array(res[out_chunk], np.float32), np.array(res[out_actions], np.float32)

        return run, meta, False
    import tempfile

    with tempfile.TemporaryDirectory(prefix="mitas-ov-") as tmp:  # removed even on errors
        stems, rest = _split(path, cut, Path(tmp))
        stems_f32 = compile_(core.read_model(str(stems)), "f32")
        tail_bf16 = compile_(core.read_model(str(rest)), "bf16")
    r_stems, r_rest = stems_f32.create_infer_request(), tail_bf16.create_infer_request()
    token_outs = {token_output(s): stems_f32.output(token_output(s)) for s in cut}
    rest_inputs = {n for i in tail_bf16.inputs for n in i.get_names()}
    out_chunk, out_actions = tail_bf16.output("chunk"), tail_bf16.output("actions")

    def run_split(feeds: dict[str, Any]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        res = r_stems.infer({s: feeds[s] for s in cut})
        tail = {k: v for k, v in feeds.items() if k in rest_inputs}
        tail.update({name: res[o] for name, o in token_outs.items()})
        out = r_rest.infer(tail)
        return np.array(out[out_chunk], np.float32), np.array(out[out_actions], np.float32)

    return run_split, meta, True


def _split(path: Path, cut: list[str], folder: Path) -> tuple[Path, Path]:
    """``path``'s graph cut at the ``tokens.<sensor>`` outputs of ``cut``, as two files in
    ``folder``: the stems of ``cut`` (their inputs -> their tokens) and the rest (those tokens,
    the other inputs -> chunk, actions)."""
    import onnx
    from onnx.utils import Extractor

    model = onnx.shape_inference.infer_shapes(onnx.load(str(path)))
    tokens = [token_output(s) for s in cut]
    others = [i.name for i in model.graph.input if i.name not in cut]
    ex = Extractor(model)
    stems, rest = folder / "stems.onnx", folder / "rest.onnx"
    onnx.save(ex.extract_model(list(cut), tokens), str(stems))
    onnx.save(ex.extract_model(tokens + others, ["chunk", "actions"]), str(rest))
    return stems, rest


def check_noise_scale(scale: float) -> None:
    """Refuse a start-noise scale that is negative or not finite (a ConfigError)."""
    if not math.isfinite(scale) or scale < 0:
        raise ConfigError(f"must be a finite number >= 0, got {scale}", field="noise_scale")


class OnnxPolicy:
    """An exported plan: sensors, K, horizon, window parameters and action statistics from the
    file's metadata; ``chunk`` (normalised) and ``plan`` (physical) run it in ``runtime`` (one of
    :data:`RUNTIMES`) with ``threads`` CPU threads (None: the runtime's default)."""

    def __init__(
        self, path: str | Path, *, threads: int | None = None, runtime: str = "onnxruntime"
    ) -> None:
        if runtime not in RUNTIMES:
            raise ConfigError(
                f"unknown runtime {runtime!r}; one of {', '.join(RUNTIMES)}", field="runtime"
            )
        self.path = Path(path)
        self.runtime = runtime
        if not self.path.is_file():
            raise ExportError("no such exported policy", path=self.path)
        #: whether bfloat16 compute is in use (``openvino-bf16`` on a CPU that has it natively,
        #: for a file with image-stem token outputs); otherwise every product is float32
        self.bf16 = False
        if runtime == "onnxruntime":
            self._run, meta = _onnxruntime(self.path, threads)
        else:
            self._run, meta, self.bf16 = _openvino(
                self.path, threads, bf16=runtime == "openvino-bf16"
            )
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
        revs = meta.get("mitas.trained_revisions")
        self.trained_revisions: dict[str, list[str]] | None = (
            None if revs is None else json.loads(revs)
        )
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
        return self._run(self._feeds(obs, noise))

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
        noise_scale: float = 1.0,
    ) -> NDArray[np.float64]:
        """Physical actions (H, d_a) [m, m, m, rad] for one observation; the start noise is
        drawn from (seed, index) and multiplied by ``noise_scale`` (0: x0 = 0). ``flow_steps``
        must be the K the file was exported with."""
        check_noise_scale(noise_scale)
        if flow_steps is not None and flow_steps != self.flow_steps:
            raise ConfigError(
                f"{self.path.name} was exported with K = {self.flow_steps} Euler steps, "
                f"not {flow_steps}",
                field="flow_steps",
                hint="export again with --flow-steps",
            )
        _, actions = self.run(obs, self.noise(seed, index) * np.float32(noise_scale))
        return actions[0].astype(np.float64)
