"""Inference latency of every policy variant: batch 1, K Euler steps, fast (cached) vs reference.

For each of the paper's nine variants it times ``policy.sample`` on one observation (encoder +
K = 10 Euler steps of the DiT head) on the CPU with ``--threads`` torch threads (default 2), and on
the GPU when one is present. Two paths run in the same process: the fast path (conditioning
keys/values and the time modulations computed once per observation, each Euler step one
TorchScript call on blocked weights: ``mitas_data/model/dit_cache.py``) and the plain reference
path (everything recomputed at every step); their calls alternate, so both meet the same machine
load. Co-trained variants are timed in their deployed form
(no Evetac branch). The zero-initialised adaLN/output layers get random non-zero weights first, so
the comparison of the two paths is not trivially 0 == 0; outputs must agree within 1e-5.

Figures: p50 / p95 wall-clock milliseconds over ``--runs`` timed calls after ``--warmup`` calls,
the fast path's p50 process CPU time (all threads; with ``--threads 1`` it is close to the latency
of an idle machine even when other jobs share the CPU), the reference path's p50 and p95, the
speed-up ratio ref p50 / fast p50, the max |fast - ref|, and the 1-minute load average before
and after, and the CPU's float32 matmul rate before and after (other jobs on a shared machine
slow every wall-clock figure; the matmul rate shows when they did). It also counts the V+G+E
plan's float32 FLOPs per part (``torch.utils.flop_counter``) and prints the floor they set at the
faster matmul rate of the run: the time one plan would take if all of it ran as fast as one large
sgemm.

Run: ``PYTHONPATH=. .venv/bin/python bench/inference.py [--runs N] [--threads T] [--json]``
(``--only "vit V"`` times MiTaS V+G+E and that one variant).
The last line is ``speedup_vs_naive: R`` for MiTaS V+G+E on the CPU (targets on a 2-core CPU:
p50 <= 130 ms and R >= 1.5); before it, ``p50_ms_vge: X``: the V+G+E plan as deployed by
``mitas export onnx``, the faster of OpenVINO with bfloat16 compute (``mitas eval policy.onnx
--runtime openvino-bf16``; float32 where the CPU has no native bf16, which the bench says) and
the same graph in ONNX Runtime (float32), timed beside the torch fast path (skip with
``--no-onnx``; ``--deployed-only`` times these alone), each with its max |difference| from the
float32 reference over 16 recorded windows (allowed: 1e-2).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mitas_data.model import MitasPolicy, build_model, preset
from mitas_data.model.flow import euler_times

VARIANTS = [
    ("vit-cnn", "V", False),
    ("vit", "V", False),
    ("sparsh-x", "V+G", False),
    ("sparsh-x", "V+G", True),
    ("sparsh-x", "V+G+E", False),
    ("mitas", "V+E", False),
    ("mitas", "V+G", False),
    ("mitas", "V+G", True),
    ("mitas", "V+G+E", False),
]


def _obs(device: torch.device, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = {
        "wrist": torch.rand(1, 6, 128, 128, generator=g),
        "gelsight": torch.rand(1, 6, 120, 160, generator=g),
        "evetac": torch.rand(1, 1, 16, 120, 160, generator=g) - 0.5,
    }
    return {k: v.to(device) for k, v in obs.items()}


def _policy(model: str, sensors: str, cotrain: bool, device: torch.device) -> MitasPolicy:
    torch.manual_seed(0)
    policy = build_model(preset(model, sensors=sensors, cotrain=cotrain))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for name, p in policy.head.named_parameters():
            if "adaLN" in name or "final.linear" in name:
                p.copy_(torch.randn(p.shape, generator=g) * 0.02)
    if cotrain:
        policy = policy.deployed()
    return policy.eval().to(device)


#: seconds of rest before each timed call (see ``_times``)
PAUSE_S = 0.05


def _times(
    fns: list[Callable[[], object]], runs: int, warmup: int, sync: Callable[[], None]
) -> list[tuple[list[float], list[float]]]:
    """Per function, sorted wall-clock and process-CPU milliseconds of ``runs`` calls; the
    functions' calls are interleaved so that they all meet the same machine load, with a pause
    of ``PAUSE_S`` before each timed call: a runtime's worker threads spin-wait for a while
    after their call (ONNX Runtime's, OpenMP's), and without the pause they would take the
    cores from the next function's call."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    sync()
    out: list[tuple[list[float], list[float]]] = [([], []) for _ in fns]
    for _ in range(runs):
        for fn, (wall, cpu) in zip(fns, out, strict=True):
            time.sleep(PAUSE_S)
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            sync()
            wall.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
    return [(sorted(w), sorted(c)) for w, c in out]


def _pct(xs: list[float], q: float) -> float:
    i = min(len(xs) - 1, max(0, round(q * (len(xs) - 1))))
    return xs[i]


def sgemm_gflops(n: int = 2048, reps: int = 5) -> float:
    """This CPU's float32 matmul rate now (GFLOPS, n x n x n, the configured threads): on a shared
    machine it tells a slow period from a slow change."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n**3 * reps / (time.perf_counter() - t0) / 1e9


def split(device: torch.device, runs: int, warmup: int, steps: int) -> dict[str, float]:
    """p50 ms of the fast path's parts for MiTaS V+G+E, each timed on its own, back to back:
    ``encoder`` (sensor tokens), ``prepare`` (keys/values and time modulations) and ``steps``
    (the K Euler steps of the head)."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    policy = _policy("mitas", "V+G+E", False, device)
    obs = _obs(device)
    noise = torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(2)).to(device)
    times = euler_times(steps, device=device)
    with torch.no_grad():
        cond = policy.encode(obs)
        cache = policy.head.prepare(cond, times)

        def run_steps() -> object:
            x = noise
            for k in range(steps):
                x = x + policy.head.forward_cached(x, k, cache) / steps
            return x

        parts = {
            "encoder": lambda: policy.encode(obs),
            "prepare": lambda: policy.head.prepare(cond, times),
            "steps": run_steps,
        }
        timed = [_times([fn], runs, warmup, sync)[0][0] for fn in parts.values()]
    return {name: round(_pct(ts, 0.5), 2) for name, ts in zip(parts, timed, strict=True)}


def plan_gflop(steps: int) -> dict[str, float]:
    """Float32 GFLOP of one MiTaS V+G+E plan on the fast path, per part (counted by
    ``torch.utils.flop_counter``: matmuls, convolutions and attention; norms and activations
    are not counted): ``encoder``, ``prepare`` and the ``steps`` (K Euler steps), and ``total``."""
    from torch.utils.flop_counter import FlopCounterMode

    policy = _policy("mitas", "V+G+E", False, torch.device("cpu"))
    obs = _obs(torch.device("cpu"))
    noise = torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(2))
    times = euler_times(steps)

    def count(fn: Callable[[], object]) -> float:
        with torch.no_grad(), FlopCounterMode(display=False) as fc:
            fn()
        return fc.get_total_flops() / 1e9

    with torch.no_grad():
        cond = policy.encode(obs)
        cache = policy.head.prepare(cond, times)
    out = {
        "encoder": count(lambda: policy.encode(obs)),
        "prepare": count(lambda: policy.head.prepare(cond, times)),
        "steps": steps * count(lambda: policy.head.forward_cached(noise, 0, cache)),
    }
    return {k: round(v, 3) for k, v in (out | {"total": sum(out.values())}).items()}


def bench(
    device: torch.device,
    runs: int,
    warmup: int,
    steps: int,
    only: str | None = None,
    on_row: Callable[[dict[str, object]], None] | None = None,
) -> list[dict[str, object]]:
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    obs = _obs(device)
    noise = torch.randn(1, 16, 4, generator=torch.Generator().manual_seed(2)).to(device)
    rows: list[dict[str, object]] = []
    variants = VARIANTS
    if only is not None:
        variants = [v for v in VARIANTS if f"{v[0]} {v[1]}" in (only, "mitas V+G+E")]
    for model, sensors, cotrain in variants:
        policy = _policy(model, sensors, cotrain, device)
        with torch.no_grad():
            fast_out = policy.sample(obs, steps=steps, noise=noise)
            ref_out = policy.sample(obs, steps=steps, noise=noise, cached=False)

        def run_fast(p: MitasPolicy = policy) -> object:
            return p.sample(obs, steps=steps, noise=noise)

        def run_ref(p: MitasPolicy = policy) -> object:
            return p.sample(obs, steps=steps, noise=noise, cached=False)

        (fast, fast_cpu), (ref, _) = _times([run_fast, run_ref], runs, warmup, sync)
        row: dict[str, object] = {
            "device": device.type,
            "model": model,
            "sensors": sensors,
            "cotrain": cotrain,
            "p50_ms": round(_pct(fast, 0.5), 2),
            "p95_ms": round(_pct(fast, 0.95), 2),
            "cpu_p50_ms": round(_pct(fast_cpu, 0.5), 2),
            "ref_p50_ms": round(_pct(ref, 0.5), 2),
            "ref_p95_ms": round(_pct(ref, 0.95), 2),
            "speedup": round(_pct(ref, 0.5) / _pct(fast, 0.5), 3),
            "max_abs_diff": float((fast_out - ref_out).abs().max()),
        }
        rows.append(row)
        if on_row is not None:
            on_row(row)
        del policy
    return rows


def deployed(runs: int, warmup: int, steps: int, threads: int) -> dict[str, object]:
    """MiTaS V+G+E as deployed by ``mitas export onnx``: the one graph in ONNX Runtime (float32)
    and in OpenVINO with bfloat16 compute (``--runtime openvino-bf16``; float32 on a CPU without
    native bf16, ``openvino_bf16_native``), ``threads`` threads each, against the torch fast
    path, calls interleaved. Accuracy: max |chunk difference| against the torch float32
    reference path (normalised units) over 16 windows of 2 recorded sim episodes, with the same
    start noise.
    ``p50_ms_vge`` is the faster deployed plan's p50 (``p50_ms_vge_path``)."""
    import tempfile

    import numpy as np

    from mitas_data.data.dataset import WindowDataset
    from mitas_data.evaluation.onnx_export import export_policy
    from mitas_data.evaluation.onnx_policy import OnnxPolicy
    from mitas_data.sim import record_sim

    policy = _policy("mitas", "V+G+E", False, torch.device("cpu"))
    lo, hi = -np.ones(4, np.float32), np.ones(4, np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        record_sim(root / "eps", task="key_insertion", episodes=2, seed=0)
        ds = WindowDataset(root / "eps", sensors="V+G+E", cache_dir=root / "cache")
        rows = [round(i * (len(ds) - 1) / 15) for i in range(16)]
        batch = ds.batch(rows)
        obs = {s: np.asarray(batch[s], np.float32) for s in policy.config.sensors}
        path = root / "policy.onnx"
        meta = {"mitas.window": json.dumps(ds.config.to_dict())}
        export_policy(policy, path, flow_steps=steps, action_min=lo, action_max=hi, meta=meta)
        graphs = {
            rt: OnnxPolicy(path, threads=threads, runtime=rt)
            for rt in ("onnxruntime", "openvino-bf16")
        }
        x0 = graphs["onnxruntime"].noise(0)
        diffs: dict[str, list[float]] = {rt: [] for rt in graphs}
        for i in range(len(rows)):
            one = {k: v[i : i + 1] for k, v in obs.items()}
            with torch.no_grad():
                ref = policy.sample(
                    {k: torch.from_numpy(v) for k, v in one.items()},
                    steps=steps,
                    noise=torch.from_numpy(x0),
                    cached=False,
                ).numpy()
            for rt, g in graphs.items():
                diffs[rt].append(float(np.abs(g.chunk(one, x0) - ref).max()))
        one = {k: v[:1] for k, v in obs.items()}
        t_obs = {k: torch.from_numpy(v) for k, v in one.items()}
        t_x0 = torch.from_numpy(x0)
        ort_g, ov_g = graphs["onnxruntime"], graphs["openvino-bf16"]
        with torch.no_grad():
            (fast, _), (ort, ort_cpu), (ovb, ovb_cpu) = _times(
                [
                    lambda: policy.sample(t_obs, steps=steps, noise=t_x0),
                    lambda: ort_g.run(one, x0),
                    lambda: ov_g.run(one, x0),
                ],
                runs,
                warmup,
                lambda: None,
            )
    ort50, ovb50 = _pct(ort, 0.5), _pct(ovb, 0.5)
    return {
        "torch_fast_p50_ms": round(_pct(fast, 0.5), 2),
        "torch_fast_p95_ms": round(_pct(fast, 0.95), 2),
        "onnx_p50_ms": round(ort50, 2),
        "onnx_p95_ms": round(_pct(ort, 0.95), 2),
        "onnx_cpu_p50_ms": round(_pct(ort_cpu, 0.5), 2),
        "onnx_vs_torch_fast": round(_pct(fast, 0.5) / ort50, 3),
        "onnx_max_abs_diff": max(diffs["onnxruntime"]),
        "openvino_bf16_p50_ms": round(ovb50, 2),
        "openvino_bf16_p95_ms": round(_pct(ovb, 0.95), 2),
        "openvino_bf16_cpu_p50_ms": round(_pct(ovb_cpu, 0.5), 2),
        "openvino_bf16_vs_onnx": round(ort50 / ovb50, 3),
        "openvino_bf16_max_abs_diff": max(diffs["openvino-bf16"]),
        "openvino_bf16_native": ov_g.bf16,
        "cpu": _cpu_name(),
        "windows": len(rows),
        # the faster deployed path (both within the 1e-2 tolerance, asserted by the tests)
        "p50_ms_vge": round(min(ovb50, ort50), 2),
        "p50_ms_vge_path": "openvino-bf16" if ovb50 <= ort50 else "onnxruntime",
    }


def _cpu_name() -> str:
    """The CPU's model name and its vector extensions that matter here (Linux; else '?')."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return "?"
    name = next(
        (ln.split(":", 1)[1].strip() for ln in info.splitlines() if "model name" in ln), "?"
    )
    flags = next(
        (ln.split(":", 1)[1].split() for ln in info.splitlines() if ln.startswith("flags")), []
    )
    ext = [f for f in ("avx2", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16") if f in flags]
    return f"{name} ({', '.join(ext) or 'no AVX2'})"


def _print_row(r: dict[str, object]) -> None:
    print(
        f"{r['device']:<4} {r['model']:<9} {r['sensors']:<6} "
        f"{'yes' if r['cotrain'] else '-':<3} "
        f"{r['p50_ms']:>8.1f} {r['p95_ms']:>8.1f} {r['cpu_p50_ms']:>8.1f} "
        f"{r['ref_p50_ms']:>8.1f} "
        f"{r['ref_p95_ms']:>8.1f} {r['speedup']:>6.2f} {r['max_abs_diff']:>10.2e}",
        flush=True,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20, help="timed calls per path and variant")
    ap.add_argument("--warmup", type=int, default=3, help="untimed calls first")
    ap.add_argument("--steps", type=int, default=10, help="Euler steps K")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--only", default=None, help="MiTaS V+G+E and this variant, e.g. 'vit V'")
    ap.add_argument("--json", action="store_true", help="print a JSON object instead of a table")
    ap.add_argument(
        "--deployed-only",
        action="store_true",
        help="only the deployed (ONNX Runtime, OpenVINO) V+G+E rows and the matmul rate",
    )
    ap.add_argument(
        "--no-onnx",
        dest="onnx",
        action="store_false",
        help="skip the deployed (ONNX Runtime, OpenVINO) V+G+E rows",
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    load0 = os.getloadavg()[0]
    gflops0 = sgemm_gflops()
    if args.deployed_only:
        onnx = deployed(args.runs, args.warmup, args.steps, args.threads)
        print(
            f"{onnx['cpu']}: threads {args.threads} of {os.cpu_count()} CPUs; load average "
            f"{load0:.2f} before, "
            f"{os.getloadavg()[0]:.2f} after; sgemm {gflops0:.0f} GFLOPS before, "
            f"{sgemm_gflops():.0f} after"
        )
        print(json.dumps(onnx, indent=1))
        print(f"p50_ms_vge: {onnx['p50_ms_vge']}")
        return 0
    devices = [torch.device("cpu")]
    if torch.cuda.is_available():
        devices.append(torch.device("cuda"))
    if not args.json:
        print(
            f"batch 1, K = {args.steps}, torch threads {args.threads} of {os.cpu_count()} CPUs, "
            f"{args.runs} runs; load average {load0:.2f} before; sgemm {gflops0:.0f} GFLOPS"
        )
        hdr = (
            f"{'dev':<4} {'model':<9} {'sensors':<6} {'co':<3} {'p50 ms':>8} {'p95 ms':>8} "
            f"{'cpu p50':>8} {'ref p50':>8} {'ref p95':>8} {'x':>6} {'max|diff|':>10}"
        )
        print(hdr)
        print("-" * len(hdr), flush=True)
    rows: list[dict[str, object]] = []
    for dev in devices:
        rows += bench(
            dev, args.runs, args.warmup, args.steps, args.only, None if args.json else _print_row
        )
    parts = split(torch.device("cpu"), args.runs, args.warmup, args.steps)
    gflop = plan_gflop(args.steps)
    onnx = deployed(args.runs, args.warmup, args.steps, args.threads) if args.onnx else None
    load1 = os.getloadavg()[0]
    gflops1 = sgemm_gflops()
    target = next(
        r
        for r in rows
        if r["device"] == "cpu" and r["model"] == "mitas" and r["sensors"] == "V+G+E"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "threads": args.threads,
                    "cpu_count": os.cpu_count(),
                    "steps": args.steps,
                    "runs": args.runs,
                    "loadavg_before": load0,
                    "loadavg_after": load1,
                    "sgemm_gflops_before": round(gflops0, 1),
                    "sgemm_gflops_after": round(gflops1, 1),
                    "rows": rows,
                    "mitas_vge_cpu_split_p50_ms": parts,
                    "mitas_vge_gflop": gflop,
                    "mitas_vge_floor_ms": round(gflop["total"] / max(gflops0, gflops1) * 1e3, 1),
                    "speedup_vs_naive": target["speedup"],
                    "deployed_vge": onnx,
                    "p50_ms_vge": onnx["p50_ms_vge"] if onnx else None,
                },
                indent=1,
            )
        )
        return 0
    print(
        "mitas V+G+E fast path, parts timed back to back (p50 ms): "
        + ", ".join(f"{k} {v:.1f}" for k, v in parts.items())
    )
    print(
        f"mitas V+G+E plan: {gflop['total']:.2f} GFLOP float32 (encoder {gflop['encoder']:.2f}, "
        f"prepare {gflop['prepare']:.2f}, {args.steps} steps {gflop['steps']:.2f}); at the "
        f"faster sgemm rate of this run, {max(gflops0, gflops1):.0f} GFLOPS, a floor of "
        f"{gflop['total'] / max(gflops0, gflops1) * 1e3:.1f} ms"
    )
    if onnx is not None:
        print(
            "mitas V+G+E deployed (mitas export onnx, ONNX Runtime), p50 / p95 ms: "
            f"{onnx['onnx_p50_ms']:.1f} / {onnx['onnx_p95_ms']:.1f} against the torch fast path "
            f"{onnx['torch_fast_p50_ms']:.1f} / {onnx['torch_fast_p95_ms']:.1f} "
            f"(x{onnx['onnx_vs_torch_fast']:.2f}); max |diff| {onnx['onnx_max_abs_diff']:.1e} "
            f"over {onnx['windows']} recorded windows"
        )
        print(
            "mitas V+G+E deployed in OpenVINO, --runtime openvino-bf16 ("
            + ("bf16" if onnx["openvino_bf16_native"] else "float32: no native bf16 here")
            + f"), p50 / p95 ms: {onnx['openvino_bf16_p50_ms']:.1f} / "
            f"{onnx['openvino_bf16_p95_ms']:.1f} (x{onnx['openvino_bf16_vs_onnx']:.2f} ONNX "
            f"Runtime float32); max |diff| {onnx['openvino_bf16_max_abs_diff']:.1e} over "
            f"{onnx['windows']} recorded windows"
        )
    print(f"load average after: {load1:.2f}; sgemm {gflops1:.0f} GFLOPS")
    print(f"mitas_vge_cpu_p50_ms: {target['p50_ms']}")
    if onnx is not None:
        print(f"p50_ms_vge: {onnx['p50_ms_vge']}")
    print(f"max_abs_diff: {max(float(r['max_abs_diff']) for r in rows):.2e}")  # type: ignore[arg-type]
    print(f"speedup_vs_naive: {target['speedup']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
