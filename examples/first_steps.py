"""Does a policy make the grasp-dependent correction at the start of an episode?

In the sim's ``key_insertion`` the feedback expert turns the in-hand yaw out in its first two or
three steps (the demos' only large yaw actions); a policy that reads the grasp from GelSight must
do the same. For the first windows of each episode of ``DATA`` this prints, over episodes: the
spread of the expert's summed dyaw over the first three actions of the chunk, its correlation
with the in-hand yaw (from the sim's outcome record), and how the policy's predicted chunk
(mean of ``--samples`` samples, K = 10 Euler steps) follows the expert's: its spread, the
correlation and the slope of a line fit (1 = follows, 0 = ignores).

Run: ``PYTHONPATH=. .venv/bin/python examples/first_steps.py RUN DATA [--windows 0,1,3,10]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from mitas_data.data.dataset import WindowDataset, find_episodes, to_model_batch
from mitas_data.evaluation.probe import privileged_targets
from mitas_data.evaluation.runs import load_run
from mitas_data.functional import minmax_unnormalize


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--windows", default="0,1,3,10", help="window numbers within each episode")
    ap.add_argument("--samples", type=int, default=4)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    loaded = load_run(args.run)
    paths = find_episodes([args.data])
    in_hand_yaw = privileged_targets(paths)[:, 2]
    ds = WindowDataset(paths, sensors=loaded.sensors, config=loaded.window, stats=loaded.stats)
    lo, hi = loaded.stats.action.min, loaded.stats.action.max
    print(f"{args.run}: {len(paths)} episodes of {args.data}")
    for k in (int(w) for w in args.windows.split(",")):
        rows = [ds.episode_rows(e)[k] for e in range(len(paths)) if len(ds.episode_rows(e)) > k]
        batch = ds.batch(rows)
        obs = to_model_batch(batch, torch.device("cpu"))
        expert = minmax_unnormalize(batch["action"].numpy(), lo, hi)
        pred = np.mean(
            [
                minmax_unnormalize(
                    loaded.policy.sample(obs, generator=torch.Generator().manual_seed(s)).numpy(),
                    lo,
                    hi,
                )
                for s in range(args.samples)
            ],
            axis=0,
        )
        e3 = np.degrees(expert[:, :3, 3].sum(axis=1))
        p3 = np.degrees(pred[:, :3, 3].sum(axis=1))
        ih = in_hand_yaw[batch["episode"].numpy()]
        print(
            f"window {k}: expert dyaw over 3 steps sd {e3.std():.2f} deg, "
            f"corr with in-hand yaw {np.corrcoef(e3, ih)[0, 1]:+.2f} | policy sd {p3.std():.2f} "
            f"deg, corr with expert {np.corrcoef(p3, e3)[0, 1]:+.2f}, "
            f"slope {np.polyfit(e3, p3, 1)[0]:.2f}"
        )


if __name__ == "__main__":
    main()
