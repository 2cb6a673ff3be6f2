"""How far does each stem's running centre lag its true mean output, and does the net rely on it?

For each checkpoint folder (``RUN/checkpoints/step_N``, or a run folder: its newest checkpoint)
of a MiTaS model with stem centring, on ``--batches`` fixed batches of 32 training windows from
``--data``: the norm of each stem's running centre, its distance to the stems' mean output on
those windows, the mean per-sample spread of the outputs around that mean, and the loss with
the checkpoint's centres and with the exact mean put in their place. A lag larger than the
spread that the loss depends on is what made the loss of centred runs rise at the end of the
learning-rate decay before ``TrainConfig.centre_with_lr`` (docs/evidence/key_insertion-paced).

Run: ``PYTHONPATH=. .venv/bin/python examples/centre_lag.py --data EPISODES CHECKPOINT [...]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from mitas_data.data.dataset import WindowDataset, to_model_batch, to_model_inputs
from mitas_data.evaluation.runs import load_run
from mitas_data.model.encoder import MitasEncoder
from mitas_data.training.sampling import StepBatchSampler, step_generator


def centre_lag(checkpoint: Path, episodes: list[Path], *, batches: int = 12) -> dict[str, float]:
    """Centre norm, lag and spread per sensor, and the loss with the checkpoint's and with the
    exact centres (the same batches and flow draws for both)."""
    run = load_run(checkpoint)
    policy = run.policy
    enc = policy.encoder
    if not isinstance(enc, MitasEncoder) or not enc.centred:
        raise SystemExit(f"{checkpoint}: not a MiTaS model with stem centring")
    ds = WindowDataset(
        episodes, sensors=policy.config.model_sensors, config=run.window, stats=run.stats
    )
    sampler = StepBatchSampler(n=len(ds), batch_size=32, seed=5, start=0, steps=batches)
    cpu = torch.device("cpu")
    data = [
        to_model_batch(to_model_inputs(ds.batch(i, compact=True), ds.config), cpu) for i in sampler
    ]

    def loss() -> float:
        with torch.no_grad():
            return float(
                np.mean(
                    [
                        float(policy.loss(b, generator=step_generator(0, i, 1)))
                        for i, b in enumerate(data)
                    ]
                )
            )

    out = {"loss": loss()}
    with torch.no_grad():
        for s in policy.config.sensors:
            z = torch.cat([enc.stems[s](b[s]) for b in data])
            mean = z.mean(0, keepdim=True)
            centre = getattr(enc, f"centre_{s}")
            out[f"{s}_centre_norm"] = float(centre.norm())
            out[f"{s}_lag"] = float((mean - centre).norm())
            out[f"{s}_spread"] = float((z - mean).norm(dim=(1, 2)).mean())
            centre.copy_(mean)
    out["loss_exact_centres"] = loss()
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--data", type=Path, required=True, help="folder of training episodes")
    ap.add_argument("--episodes", type=int, default=40, help="first N episodes of --data")
    ap.add_argument("--batches", type=int, default=12)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    episodes = sorted(args.data.glob("*.mcap"))[: args.episodes]
    for ck in args.checkpoints:
        r = centre_lag(ck, episodes, batches=args.batches)
        cells = ", ".join(f"{k} {v:.3g}" for k, v in r.items())
        print(f"{ck}: {cells}")


if __name__ == "__main__":
    main()
