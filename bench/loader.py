"""Benchmark: WindowDataset throughput (V+G+E, full size) beside what training consumes.

Writes synthetic episodes with EpisodeWriter (sim-like: wrist 160×120 JPEG and GelSight 160×120
lossless at 25 Hz, Evetac raw events on a 640×480 sensor at ~300 k events/s in 1 ms packets,
15 Hz actions), then measures, on this machine:

* cold: a fresh cache (building it: decode, resize, stack events) plus one epoch, 2 workers;
* from cache: epochs over the built cache, 2 workers, shuffled, batch 64;
* training: optimiser steps of the MiTaS V+G+E model (``mitas_data.model``, paper sizes; or the
  ``tiny`` preset with ``--model tiny``) on batches from the dataset, windows/s = batch / step.

Loader and training are measured one after the other (on a 2-core machine they would share the
cores). Run: ``PYTHONPATH=. .venv/bin/python bench/loader.py [--episodes 4 --seconds 10]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mitas_data.data.dataset import WindowDataset, to_model_inputs
from mitas_data.episode import EVENT_DTYPE, EpisodeInfo, EpisodeWriter, SensorInfo

T0 = 1_700_000_000 * 10**9
MS = 1_000_000


def write_bench_episode(path: Path, *, seconds: float, seed: int, events_per_ms: int) -> None:
    rng = np.random.default_rng(seed)
    sensors = {
        "wrist": SensorInfo("bench-rgb", "b", 160, 120, 25.0),
        "gelsight": SensorInfo("bench-gs", "b", 160, 120, 25.0),
        "evetac": SensorInfo("bench-dvs", "b", 640, 480, 1000.0),
        "ee_pose": SensorInfo("bench", "b", 0, 0, 15.0),
        "action": SensorInfo("bench", "b", 0, 0, 15.0),
    }
    info = EpisodeInfo(
        task="bench",
        episode_index=seed,
        operator="bench",
        robot="sim-4dof",
        rig="bench",
        control_rate_hz=15.0,
    )
    end = T0 + int(seconds * 1e9)
    yy, xx = np.mgrid[0:120, 0:160]
    with EpisodeWriter(path, info=info, sensors=sensors, overwrite=True) as w:
        for k, t in enumerate(range(T0, end, 10**9 // 15)):
            w.write_action(t, rng.normal(0, 0.005, 4))
            w.write_pose(t, position_m=(0.0, 0.0, 0.1 + k * 1e-4), yaw_rad=0.0)
        for k, t in enumerate(range(T0 + 3 * MS, end, 40 * MS)):
            base = ((xx + yy + 3 * k) % 256).astype(np.uint8)
            img = np.stack([base, base[::-1], np.full_like(base, k % 256)], axis=-1)
            w.write_image("wrist", t, img)
            w.write_image("gelsight", t + 7 * MS, img[:, ::-1].copy())
        for t in range(T0, end, MS):
            n = int(rng.poisson(events_per_ms))
            ev = np.zeros(n, EVENT_DTYPE)
            ev["t"] = np.sort(t + rng.integers(0, MS, n))
            ev["x"] = rng.integers(0, 640, n)
            ev["y"] = rng.integers(0, 480, n)
            ev["p"] = rng.integers(0, 2, n)
            w.write_events(t, ev)
        w.set_outcome(success=True)


def epoch_rate(
    ds: WindowDataset, *, batch: int, workers: int, epochs: int, fast: bool, compact: bool = False
) -> float:
    """Windows per second over ``epochs`` shuffled epochs (worker start-up included).

    ``fast``: ``ds.loader()`` (whole batches filled in shared memory); else a plain DataLoader
    with per-item ``__getitem__`` and ``default_collate``. ``compact``: integer batches (the
    float conversion is left to the training device, see ``to_model_inputs``).
    """
    if fast:
        loader = ds.loader(batch_size=batch, num_workers=workers, seed=0, compact=compact)
    else:
        loader = torch.utils.data.DataLoader(
            ds,
            batch_size=batch,
            shuffle=True,
            generator=torch.Generator().manual_seed(0),
            num_workers=workers,
            persistent_workers=workers > 0,
        )
    n = 0
    t0 = time.perf_counter()
    for _ in range(epochs):
        for b in loader:
            n += int(b["action"].shape[0])
    return n / (time.perf_counter() - t0)


def training_rate(
    ds: WindowDataset, *, model_name: str, batch: int, steps: int
) -> tuple[float, str]:
    """Windows per second consumed by optimiser steps (forward, backward, Adam)."""
    try:
        from mitas_data.model import build_model, preset
    except ImportError:  # pragma: no cover - the model lands separately
        build_model = preset = None  # type: ignore[assignment]
    loader = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, num_workers=0)
    b = next(iter(loader))
    if build_model is not None and preset is not None:
        model = build_model(preset(model_name, sensors="V+G+E"))
        label = f"mitas_data.model preset {model_name!r} V+G+E"

        def step_loss() -> torch.Tensor:
            return model.loss(b, generator=torch.Generator().manual_seed(1))
    else:  # stand-in: a conv stem per sensor and an MLP head
        model = torch.nn.ModuleDict(
            {
                "wrist": torch.nn.Conv2d(6, 64, 8, 8),
                "gelsight": torch.nn.Conv2d(6, 64, 8, 8),
                "evetac": torch.nn.Conv3d(1, 64, (4, 8, 8), (4, 8, 8)),
                "head": torch.nn.LazyLinear(64),
            }
        )
        label = "stand-in (mitas_data.model not importable)"

        def step_loss() -> torch.Tensor:
            f = [
                model[k](b[k]).flatten(1).mean(1, keepdim=True)
                for k in ("wrist", "gelsight", "evetac")
            ]
            return model["head"](torch.cat(f, 1)).pow(2).mean()

    opt = torch.optim.Adam(model.parameters(), lr=1e-4, betas=(0.95, 0.999), weight_decay=1e-6)
    model.train()
    times = []
    for i in range(steps + 1):
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        step_loss().backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        if i:  # first step warms up
            times.append(time.perf_counter() - t0)
    return batch / float(np.median(times)), label


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--events-per-ms", type=int, default=300)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--model", default="mitas", help="model preset: mitas (paper) or tiny")
    ap.add_argument("--train-steps", type=int, default=3)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="mitas-bench-loader-") as tmp:
        root, cache = Path(tmp) / "data", Path(tmp) / "cache"
        t0 = time.perf_counter()
        for i in range(args.episodes):
            write_bench_episode(
                root / f"ep{i:03d}.mcap",
                seconds=args.seconds,
                seed=i,
                events_per_ms=args.events_per_ms,
            )
        took = time.perf_counter() - t0
        print(f"wrote {args.episodes} episodes x {args.seconds:g} s in {took:.1f} s")

        t0 = time.perf_counter()
        ds = WindowDataset(root, sensors="V+G+E", cache_dir=cache)
        build = time.perf_counter() - t0
        t1 = time.perf_counter()
        epoch_rate(ds, batch=args.batch, workers=args.workers, epochs=1, fast=True)
        cold = len(ds) / (build + time.perf_counter() - t1)
        shapes = {k: tuple(v.shape) for k, v in ds[0].items() if hasattr(v, "shape")}
        print(f"windows: {len(ds)}  shapes: {shapes}")
        print(f"cache build: {build:.1f} s ({len(ds) / build:.0f} windows/s)")
        print(f"loader cold (build + 1 epoch, {args.workers} workers): {cold:8.0f} windows/s")

        warm_ds = WindowDataset(root, sensors="V+G+E", cache_dir=cache)
        assert warm_ds.cache_built == []
        kw = dict(batch=args.batch, epochs=args.epochs)
        warm = epoch_rate(warm_ds, workers=args.workers, fast=True, **kw)
        plain = epoch_rate(warm_ds, workers=args.workers, fast=False, **kw)
        single = epoch_rate(warm_ds, workers=0, fast=True, **kw)
        compact = epoch_rate(warm_ds, workers=args.workers, fast=True, compact=True, **kw)
        b = warm_ds.batch(list(range(min(args.batch, len(warm_ds)))), compact=True)
        t0 = time.perf_counter()
        to_model_inputs(b, warm_ds.config)
        conv = len(b["action"]) / (time.perf_counter() - t0)
        print(
            f"loader from cache, ds.loader() ({args.workers} workers, batch {args.batch}): "
            f"{warm:8.0f} windows/s"
        )
        print(
            f"loader from cache, plain DataLoader ({args.workers} workers): {plain:8.0f} windows/s"
        )
        print(f"loader from cache, ds.loader() in process:          {single:8.0f} windows/s")
        print(
            f"loader from cache, ds.loader(compact=True) ({args.workers} workers): "
            f"{compact:8.0f} windows/s  (to_model_inputs on this CPU: {conv:.0f} windows/s)"
        )

        train, label = training_rate(
            warm_ds, model_name=args.model, batch=args.batch, steps=args.train_steps
        )
        print(f"training consumes ({label}, batch {args.batch}, CPU): {train:8.1f} windows/s")
        print(f"loader_from_cache_vs_training: {warm / train:.1f}")
        print(f"loader_from_cache_compact_vs_training: {compact / train:.1f}")
        # issue 18's target: >= 2,000 windows/s, V+G+E full size, 2 cores, from cache, in the
        # form train() takes (compact; converted on the training device by to_model_inputs)
        print(f"loader_compact_windows_per_s: {compact:.0f} (target >= 2000)")


if __name__ == "__main__":
    main()
