"""Benchmark: real-time factor of the simulated rig on one core, with and without writing.

For each task, ``--episodes`` expert episodes (fixed seeds) run pinned to one CPU, best of
``--repeat``:
- ``sim``: env + expert only (physics at 1 kHz, wrist and GelSight at 25 Hz, Evetac renders and
  events at 1 kHz, integrated frames at 200 Hz);
- ``record``: the same episodes written to episode files by ``record_sim_episode`` (JPEG wrist,
  lossless tactile, zstd chunks, close and fsync included).
Real-time factor = simulated seconds / seconds of the clock (target >= 5). The default clock is
this process's CPU time (``--clock cpu``), which other jobs on a shared machine do not inflate
(much); ``--clock wall`` uses perf_counter. A breakdown shows where one simulated second goes
(ms of the clock per component, one run, not best-of), to locate a missed target.

Run: ``PYTHONPATH=. .venv/bin/python bench/sim.py [--episodes N] [--repeat N] [--clock C]``
The last line is ``sim_x_realtime: S  record_x_realtime: R`` (worst task).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import defaultdict
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import best_of, now, pin_one_core, set_clock

from mitas_data.episode import EpisodeWriter
from mitas_data.sim import TASKS, make_env, record_sim_episode
from mitas_data.sim.camera import WristCamera
from mitas_data.sim.env import SimEnv
from mitas_data.sim.evetac_stream import EvetacStream
from mitas_data.sim.gelsight import GelSightRenderer
from mitas_data.sim.tasks.base import Task


def _run(env: SimEnv, seeds: list[int]) -> float:
    """Run the expert over ``seeds``; returns simulated seconds."""
    steps = 0
    for s in seeds:
        env.reset(seed=s)
        while True:
            steps += 1
            if env.step(env.expert_action()).done:
                break
    return steps / env.config.clock.control_rate_hz


def _record(task: str, seeds: list[int], folder: Path) -> float:
    sim_s = 0.0
    env = make_env(task, seed=0)
    for i, s in enumerate(seeds):
        r = record_sim_episode(folder / f"e{i}.mcap", task=task, seed=s, overwrite=True, env=env)
        sim_s += r.duration_s
    return sim_s


def _breakdown(task: str, seeds: list[int], folder: Path) -> dict[str, float]:
    """Wall ms per simulated second by component (wrapping methods for timing only)."""
    acc: dict[str, float] = defaultdict(float)
    targets: list[tuple[type, str, str]] = [
        (TASKS[task], "tick", "physics"),
        (WristCamera, "render", "wrist"),
        (GelSightRenderer, "render", "gelsight"),
        (EvetacStream, "step", "evetac"),
        (Task, "expert", "expert"),
    ]
    for name in ("write_image", "write_events", "write_pose", "write_action", "write_gripper"):
        targets.append((EpisodeWriter, name, "writer"))
    targets.append((EpisodeWriter, "close", "writer"))
    saved = []
    for cls, meth, label in targets:
        orig = getattr(cls, meth)
        saved.append((cls, meth, orig))

        def wrapped(*a: Any, _o: Callable[..., Any] = orig, _l: str = label, **k: Any) -> Any:
            t0 = now()
            try:
                return _o(*a, **k)
            finally:
                acc[_l] += now() - t0

        setattr(cls, meth, wrapped)
    try:
        t0 = now()
        sim_s = _record(task, seeds, folder)
        total = now() - t0
    finally:
        for cls, meth, orig in saved:
            setattr(cls, meth, orig)
    out = {k: 1000 * v / sim_s for k, v in acc.items()}
    out["other"] = 1000 * total / sim_s - sum(out.values())
    out["total"] = 1000 * total / sim_s
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="cpu: process CPU time (robust to other load on a shared machine); wall: perf_counter",
    )
    args = ap.parse_args()
    set_clock(args.clock)
    cpu = pin_one_core()
    seeds = [100 + i for i in range(args.episodes)]
    report: dict[str, Any] = {
        "cpu": cpu,
        "clock": args.clock,
        "episodes": args.episodes,
        "tasks": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for task in TASKS:
            env = make_env(task, seed=0)
            t_sim, sim_s = best_of(args.repeat, partial(_run, env, seeds))
            t_rec, rec_s = best_of(args.repeat, partial(_record, task, seeds, folder))
            size = sum(p.stat().st_size for p in folder.glob("e*.mcap"))
            report["tasks"][task] = {
                "sim_seconds": sim_s,
                "sim_x_realtime": sim_s / t_sim,
                "record_x_realtime": rec_s / t_rec,
                "file_mb_per_sim_s": size / 1e6 / rec_s,
                "ms_per_sim_s": _breakdown(task, seeds, folder),
            }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(
            f"simulated rig, one core (cpu {cpu}), {args.clock} clock, "
            f"{args.episodes} expert episodes per task"
        )
        for task, r in report["tasks"].items():
            print(
                f"{task:14s} {r['sim_seconds']:6.1f} sim s   sim {r['sim_x_realtime']:5.2f}x  "
                f"record {r['record_x_realtime']:5.2f}x real time   "
                f"{r['file_mb_per_sim_s']:.2f} MB per sim s"
            )
            parts = "  ".join(f"{k} {v:.0f}" for k, v in sorted(r["ms_per_sim_s"].items()))
            print(f"{'':14s} {args.clock} ms per sim s: {parts}")
    worst_sim = min(r["sim_x_realtime"] for r in report["tasks"].values())
    worst_rec = min(r["record_x_realtime"] for r in report["tasks"].values())
    print(f"sim_x_realtime: {worst_sim:.2f}  record_x_realtime: {worst_rec:.2f}")


if __name__ == "__main__":
    main()
