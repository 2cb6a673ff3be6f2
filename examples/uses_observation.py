"""Does a policy's action depend on what it observes? The check that tells a blind head apart.

For ``--windows`` windows of the episodes in ``DATA`` (one per episode, at ``--window``), this
samples the policy's action chunk twice with the same flow noise: once with each window's own
observation and once with the observations of the batch permuted. It prints the mean |change| of
the normalised action chunk caused by the permutation, next to the change caused by another noise
draw with the observation kept, and the spread of the conditioning tokens across observations
relative to their spread overall (after training a collapsed encoder gives about 0.01; at
initialisation it is about 0.5). A head whose permutation change is tiny against the noise change
ignores its input, however well ``mitas probe`` reads the grasp from the tokens.

Run: ``PYTHONPATH=. .venv/bin/python examples/uses_observation.py RUN DATA [--window 0]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from mitas_data.data.dataset import WindowDataset, find_episodes, to_model_batch
from mitas_data.evaluation.runs import load_run


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--window", type=int, default=0, help="window number within each episode")
    ap.add_argument("--windows", type=int, default=32, help="episodes (one window each)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    loaded = load_run(args.run)
    paths = find_episodes([args.data])[: args.windows]
    ds = WindowDataset(paths, sensors=loaded.sensors, config=loaded.window, stats=loaded.stats)
    rows = [
        r[args.window]
        for r in (ds.episode_rows(e) for e in range(len(paths)))
        if len(r) > args.window
    ]
    obs = to_model_batch(ds.batch(rows), torch.device("cpu"))
    perm = torch.arange(len(rows)).roll(1)
    shuffled = {k: v[perm] if k in loaded.sensors else v for k, v in obs.items()}
    policy = loaded.policy
    with torch.no_grad():
        cond = policy.encode(obs, loaded.sensors)
        a = policy.sample(obs, generator=torch.Generator().manual_seed(0))
        b = policy.sample(shuffled, generator=torch.Generator().manual_seed(0))
        c = policy.sample(obs, generator=torch.Generator().manual_seed(1))
    spread = float(cond.std(0).mean() / cond.std())
    print(f"{args.run}: {len(rows)} windows (window {args.window}) of {args.data}")
    print(f"conditioning tokens: spread across observations / overall = {spread:.3f}")
    permuted, redrawn = float((a - b).abs().mean()), float((a - c).abs().mean())
    print(
        f"mean |change| of the normalised chunk: permuted observations {permuted:.2e}, "
        f"another noise draw {redrawn:.2e}"
    )


if __name__ == "__main__":
    main()
