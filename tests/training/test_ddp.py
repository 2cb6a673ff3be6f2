"""Two DDP processes (gloo, CPU) train the same weights as one process on the same global batch,
with and without co-training."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mitas_data.training.checkpoint import load_checkpoint
from mitas_data.training.config import TrainConfig
from mitas_data.training.loop import train
from tests.episode.conftest import write_synthetic

ROOT = Path(__file__).resolve().parents[2]
CFG = TrainConfig(
    steps=3,
    batch_size=8,
    val_fraction=0.34,
    val_every=2,
    checkpoint_every=3,
    warmup_steps=1,
    lr_policy=1e-3,
    lr_encoder=1e-3,
)


COTRAIN = TrainConfig(**{**CFG.to_dict(), "betas": CFG.betas, "sensors": "V+G", "cotrain": True})


def config(name: str) -> TrainConfig:
    return {"plain": CFG, "cotrain": COTRAIN}[name]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["plain", "cotrain"])
def test_two_processes_equal_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str
) -> None:
    cfg = config(name)
    cache = tmp_path / "cache"
    monkeypatch.setenv("MITAS_CACHE_DIR", str(cache))
    data = tmp_path / "episodes"
    for i in range(3):  # 2 train episodes + 1 validation episode (validated every 2 steps)
        write_synthetic(data / f"ep{i}.mcap", duration_s=2.0, seed=i)
    single = train([data], tmp_path / "single", cfg)
    env = {**os.environ, "MITAS_CACHE_DIR": str(cache), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc-per-node",
            "2",
            str(ROOT / "tests" / "training" / "ddp_train.py"),
            str(data),
            str(tmp_path / "ddp"),
            name,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [
        json.loads(line) for line in (tmp_path / "ddp" / "metrics.jsonl").read_text().splitlines()
    ]
    assert [r["step"] for r in rows if "val_loss" in r] == [2, 3]  # validation ran under DDP
    a = load_checkpoint(single.checkpoint).model
    b = load_checkpoint(tmp_path / "ddp").model
    assert a.keys() == b.keys()
    moved = 0
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-6, msg=k)
    init = train(
        [data], tmp_path / "zero", TrainConfig(**{**cfg.to_dict(), "steps": 1, "betas": cfg.betas})
    )
    z = load_checkpoint(init.checkpoint).model
    moved = sum(not torch.equal(z[k], a[k]) for k in a)
    assert moved > len(a) // 2  # the comparison is not between untrained weights
