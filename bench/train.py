"""Benchmark: training samples/s of MiTaS V+G+E (tiny and paper presets) next to the loader.

Records a few simulated ``key_insertion`` episodes, builds the window cache once, then measures
on this machine, in the same run:

* **train**: optimiser steps exactly as :func:`mitas_data.training.loop.train` takes them (the
  paper's optimiser groups, :func:`~mitas_data.training.objective.policy_loss` with its per-sample
  flow noise, gradient clipping 1.0, Adam step) for ``preset="tiny"`` and ``preset="paper"``, on CPU
  and on CUDA when present; samples/s = batch / median step time (first step excluded);
* **loader**: windows/s that :class:`~mitas_data.data.dataset.WindowDataset` delivers from the
  warm cache, with 0 and 2 DataLoader workers, for the path ``train()`` uses (per-item
  ``__getitem__`` + ``default_collate`` under a ``StepBatchSampler``) and for ``ds.loader()``
  (whole batches filled in shared memory).

``headroom`` is the windows/s of the loader ``train()`` uses by default (per item, 0 workers)
over training samples/s, ``best`` the same for the fastest loader: above 1, it keeps up.
Wall-clock times; on a shared machine repeat and compare ratios, not absolutes.

Run: ``PYTHONPATH=. .venv/bin/python bench/train.py [--paper-batch 4] [--threads 1] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch


def train_rate(
    ds: Any, *, preset: str, batch: int, steps: int, device: str, seed: int = 0
) -> dict[str, Any]:
    """Samples/s of ``steps`` optimiser steps (after one warm-up step) of ``preset`` V+G+E."""
    from torch import nn

    from mitas_data.data.dataset import to_model_batch
    from mitas_data.model import build_model
    from mitas_data.training.config import TrainConfig
    from mitas_data.training.distributed import Dist
    from mitas_data.training.loop import make_optimizer, set_lr
    from mitas_data.training.objective import policy_loss

    cfg = TrainConfig(preset=preset, sensors="V+G+E", batch_size=batch, steps=steps + 1, seed=seed)
    torch.manual_seed(seed)
    policy = build_model(cfg.model_config()).to(device)
    opt = make_optimizer(policy, cfg)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(ds), size=batch, replace=len(ds) < batch)
    items = [ds[int(i)] for i in idx]
    batch_t = to_model_batch(torch.utils.data.default_collate(items), torch.device(device))
    env, times = Dist(), []
    for step in range(steps + 1):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        set_lr(opt, cfg, step)
        loss = policy_loss(policy, batch_t, cfg, step, env)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip)
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()
        if step:
            times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    return {
        "what": f"train {preset}",
        "device": device,
        "batch": batch,
        "steps": steps,
        "step_ms_p50": med * 1e3,
        "samples_per_s": batch / med,
        "parameters": int(sum(p.numel() for p in policy.parameters())),
        "final_loss": float(loss.detach()),
    }


def loader_rate(ds: Any, *, batch: int, workers: int, batches: int, path: str) -> dict[str, Any]:
    """Windows/s over ``batches`` shuffled batches (worker start-up included)."""
    from mitas_data.training.sampling import StepBatchSampler

    if path == "train()":
        sampler = StepBatchSampler(n=len(ds), batch_size=batch, seed=0, start=0, steps=batches)
        loader: Any = torch.utils.data.DataLoader(ds, batch_sampler=sampler, num_workers=workers)
    else:
        loader = ds.loader(batch_size=batch, num_workers=workers, seed=0, drop_last=True)
    n, k, t0 = 0, 0, time.perf_counter()
    while k < batches:  # epochs of ds.loader() until ``batches`` batches
        for b in loader:
            n, k = n + int(b["action"].shape[0]), k + 1
            if k >= batches:
                break
    rate = n / (time.perf_counter() - t0)
    del loader  # ends persistent workers
    return {"what": f"loader {path}", "workers": workers, "batch": batch, "windows_per_s": rate}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3, help="sim episodes to record")
    ap.add_argument("--batch", type=int, default=64, help="batch of the tiny preset and loader")
    ap.add_argument("--paper-batch", type=int, default=4, help="paper preset batch on CPU")
    ap.add_argument("--steps", type=int, default=5, help="timed optimiser steps, tiny preset")
    ap.add_argument("--paper-steps", type=int, default=2, help="timed steps, paper on CPU")
    ap.add_argument("--loader-batches", type=int, default=12)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from mitas_data.data.dataset import WindowDataset
    from mitas_data.sim import record_sim

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="mitas-bench-train-") as tmp:
        data, cache = Path(tmp) / "episodes", Path(tmp) / "cache"
        t0 = time.perf_counter()
        record_sim(data, task="key_insertion", episodes=args.episodes, seed=0)
        record_s = time.perf_counter() - t0
        WindowDataset(data, sensors="V+G+E", cache_dir=cache)  # builds the cache
        ds = WindowDataset(data, sensors="V+G+E", cache_dir=cache)
        warm = not ds.cache_built
        for workers in (0, 2):
            for path in ("train()", "ds.loader()"):
                rows.append(
                    loader_rate(
                        ds,
                        batch=args.batch,
                        workers=workers,
                        batches=args.loader_batches,
                        path=path,
                    )
                )
        devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
        for dev in devices:
            for preset in ("tiny", "paper"):
                small = preset == "tiny" or dev == "cuda"
                b = args.batch if small else args.paper_batch
                n = args.steps if small else args.paper_steps
                rows.append(train_rate(ds, preset=preset, batch=b, steps=n, device=dev))
    loaders = [r for r in rows if "windows_per_s" in r]
    best_loader = max(r["windows_per_s"] for r in loaders)
    # what train() reads through by default: per-item windows, TrainConfig.num_workers = 0
    train_loader = next(
        r["windows_per_s"] for r in loaders if r["what"] == "loader train()" and not r["workers"]
    )
    for r in rows:
        if "samples_per_s" in r:
            r["headroom"] = train_loader / r["samples_per_s"]
            r["headroom_best_loader"] = best_loader / r["samples_per_s"]
    info = {
        "cpu_cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "episodes": args.episodes,
        "windows": len(ds),
        "warm_cache": warm,
        "record_s": record_s,
        "load1": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps({"machine": info, "rows": rows}, indent=2))
        return 0
    print(
        f"{info['cpu_cores']} cores, torch {info['torch']} ({info['torch_threads']} threads), "
        f"cuda: {info['cuda']}; {len(ds)} windows from {args.episodes} sim episodes "
        f"(warm cache: {warm}); load average {info['load1']:.2f}"
    )
    hdr = f"{'what':<22}{'device':>7}{'batch':>7}{'workers':>9}{'per s':>11}{'step ms':>10}"
    hdr += f"{'headroom':>10}{'best':>7}"
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        if "windows_per_s" in r:
            print(
                f"{r['what']:<22}{'cpu':>7}{r['batch']:>7}{r['workers']:>9}"
                f"{r['windows_per_s']:>11.0f}"
            )
        else:
            print(
                f"{r['what']:<22}{r['device']:>7}{r['batch']:>7}{'':>9}"
                f"{r['samples_per_s']:>11.1f}{r['step_ms_p50']:>10.0f}{r['headroom']:>10.1f}"
                f"{r['headroom_best_loader']:>7.1f}"
            )
    print(f"loader_train_path_windows_per_s: {train_loader:.0f}")
    print(f"loader_best_windows_per_s: {best_loader:.0f}")
    for r in rows:
        if "samples_per_s" in r:
            key = f"train_{r['what'].split()[1]}_{r['device']}"
            print(f"{key}_samples_per_s: {r['samples_per_s']:.1f}")
            print(f"{key}_loader_headroom: {r['headroom']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
