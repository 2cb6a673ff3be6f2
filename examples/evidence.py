"""Does tactile sensing help? The tiny MiTaS preset trained on V, V+G and V+G+E, measured in sim.

One command (about 25 min on a shared 2-core CPU, 1 torch thread)::

    PYTHONPATH=. .venv/bin/python examples/evidence.py --out docs/evidence

Steps, all on the simulated ``key_insertion`` task and deterministic for ``--seed``:

1. record ``--train-episodes`` expert episodes for training and ``--heldout`` more (another
   dataset seed) for the offline evaluation;
2. train the tiny preset once per sensor set, same seed, same steps, same options
   (:data:`mitas_cli.pipeline.DEMO_TRAIN_OPTIONS`, i.e. the ``examples/train_tiny.toml`` recipe);
3. held-out action MSE (normalised [-1, 1] and physical units) of each against predicting the
   training statistics' mean action and against the vision-only model;
4. ``--rollouts`` closed-loop rollouts per model on the same reset seeds (paired), success with a
   95 % Wilson interval.

Writes ``results.json`` (after every stage, so a partial run still reports), ``README.md`` (the
tables) and ``loss_curves.png`` under ``--out``; episodes and runs go under ``--work``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

DIMS = ("dx", "dy", "dz", "dyaw")
SENSOR_SETS = ("V", "V+G", "V+G+E")
TASK = "key_insertion"


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def mean_action_mse(run: Path, data: list[Path]) -> dict[str, dict[str, float]]:
    """MSE of always predicting the run's training-statistics mean action, over the masked chunk
    steps that :func:`mitas_data.evaluation.offline.evaluate_offline` scores (normalised and m²,
    rad²)."""
    from mitas_data.data.dataset import WindowDataset
    from mitas_data.evaluation.runs import load_run
    from mitas_data.functional import minmax_normalize, minmax_unnormalize

    loaded = load_run(run)
    ds = WindowDataset(data, sensors="V", config=loaded.window, stats=loaded.stats)
    a = loaded.stats.action
    mean_n = minmax_normalize(a.mean, a.min, a.max).astype(np.float64)
    mean_p = minmax_unnormalize(mean_n, a.min, a.max).astype(np.float64)
    sum_n, sum_p, count = np.zeros(4), np.zeros(4), 0.0
    for b0 in range(0, len(ds), 256):
        b = ds.batch(list(range(b0, min(len(ds), b0 + 256))), shared=False)
        y = b["action"].numpy().astype(np.float64)
        m = b["action_mask"].numpy()[..., None].astype(np.float64)
        y_p = minmax_unnormalize(y, a.min, a.max).astype(np.float64)
        sum_n += (((y - mean_n) ** 2) * m).sum(axis=(0, 1))
        sum_p += (((y_p - mean_p) ** 2) * m).sum(axis=(0, 1))
        count += float(m.sum())
    c = max(count, 1.0)
    return {
        "mse_normalised": {d: float(v / c) for d, v in zip(DIMS, sum_n, strict=True)},
        "mse_physical": {d: float(v / c) for d, v in zip(DIMS, sum_p, strict=True)},
    }


def zero_noise_mse(
    run: Path, data: list[Path], *, steps: int = 10
) -> tuple[dict[str, float], list[float]]:
    """Normalised action MSE when the flow is integrated from x0 = 0 instead of N(0, I) noise:
    a deterministic decode near the centre of the learned distribution, which separates what the
    model knows from the variance a single random sample adds (the MSE of one sample of a perfect
    model is the mean baseline's *plus* the conditional variance). Also the mean over dimensions
    per held-out episode, for paired comparisons."""
    import torch

    from mitas_data.data.dataset import WindowDataset, to_model_batch
    from mitas_data.evaluation.runs import load_run

    loaded = load_run(run)
    ds = WindowDataset(data, sensors=loaded.sensors, config=loaded.window, stats=loaded.stats)
    cfg = loaded.policy.config
    total, count = np.zeros(4), 0.0
    ep_sum, ep_count = np.zeros(len(ds.episodes)), np.zeros(len(ds.episodes))
    for b0 in range(0, len(ds), 64):
        b = ds.batch(list(range(b0, min(len(ds), b0 + 64))), shared=False)
        obs = to_model_batch(b, torch.device("cpu"))
        x0 = torch.zeros(len(b["action"]), cfg.horizon, cfg.action_dim)
        pred = loaded.policy.sample(obs, steps=steps, noise=x0).numpy().astype(np.float64)
        y = b["action"].numpy().astype(np.float64)
        m = b["action_mask"].numpy()[..., None].astype(np.float64)
        sq = ((pred - y) ** 2) * m
        total += sq.sum(axis=(0, 1))
        count += float(m.sum())
        np.add.at(ep_sum, b["episode"].numpy(), sq.sum(axis=(1, 2)) / 4)
        np.add.at(ep_count, b["episode"].numpy(), m.sum(axis=(1, 2)))
    per_dim = {d: float(v / max(count, 1.0)) for d, v in zip(DIMS, total, strict=True)}
    return per_dim, [float(v) for v in ep_sum / np.maximum(ep_count, 1.0)]


def loss_curve(run: Path) -> dict[str, list[float]]:
    """Training loss (mean per block of steps) and validation losses from ``metrics.jsonl``."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    losses = np.array([r["loss"] for r in rows])
    block = max(1, len(losses) // 20)
    n = len(losses) // block * block
    means = losses[:n].reshape(-1, block).mean(axis=1) if n else losses
    val = [(r["step"], r["val_loss"]) for r in rows if "val_loss" in r]
    sps = [r["samples_per_s"] for r in rows[1:]] or [0.0]
    return {
        "block_steps": [float(block * (i + 1)) for i in range(len(means))],
        "train_loss": [float(v) for v in means],
        "val_steps": [float(s) for s, _ in val],
        "val_loss": [float(v) for _, v in val],
        "median_samples_per_s": [float(np.median(sps))],
    }


def plot_curves(curves: dict[str, dict[str, list[float]]], path: Path) -> None:
    """Loss curves of every model as a PNG drawn with OpenCV (no matplotlib here)."""
    import cv2

    w, h, pad = 720, 420, 50
    img = np.full((h, w, 3), 255, np.uint8)
    colours = {"V": (200, 80, 0), "V+G": (0, 150, 0), "V+G+E": (0, 0, 220)}
    xs = [x for c in curves.values() for x in c["block_steps"] + c["val_steps"]]
    ys = [y for c in curves.values() for y in c["train_loss"] + c["val_loss"]]
    if not xs:
        return
    x_max = max(xs)
    y_lo, y_hi = float(np.log10(max(min(ys), 1e-6))), float(np.log10(max(max(ys), 1e-6)))
    y_hi = y_hi if y_hi > y_lo else y_lo + 1

    def pt(x: float, y: float) -> tuple[int, int]:  # y: a loss, drawn on a log axis
        ly = float(np.log10(max(y, 1e-6)))
        return (
            int(pad + (w - 2 * pad) * x / x_max),
            int(h - pad - (h - 2 * pad) * (ly - y_lo) / (y_hi - y_lo)),
        )

    cv2.rectangle(img, (pad, pad), (w - pad, h - pad), (0, 0, 0), 1)
    for frac in (0.0, 0.5, 1.0):
        y = float(10 ** (y_lo + frac * (y_hi - y_lo)))
        cv2.putText(img, f"{y:.3f}", (2, pt(0, y)[1] + 4), 0, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"step {int(x_max)}", (w - pad - 60, h - pad + 18), 0, 0.4, (0, 0, 0), 1)
    title = "flow-matching loss, log scale (solid: train, dots: val)"
    cv2.putText(img, title, (pad, pad - 12), 0, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for k, (name, c) in enumerate(curves.items()):
        col = colours.get(name, (90, 90, 90))
        line = [pt(x, y) for x, y in zip(c["block_steps"], c["train_loss"], strict=True)]
        for a, b in itertools.pairwise(line):
            cv2.line(img, a, b, col, 2, cv2.LINE_AA)
        for x, y in zip(c["val_steps"], c["val_loss"], strict=True):
            cv2.circle(img, pt(x, y), 4, col, -1, cv2.LINE_AA)
        cv2.putText(img, name, (w - pad - 70, pad + 20 + 18 * k), 0, 0.5, col, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def _plain(o: Any) -> Any:
    """JSON fallback for numpy scalars and paths."""
    return o.item() if hasattr(o, "item") else str(o)


def _fmt(x: float) -> str:
    return f"{x:.4f}"


def write_readme(res: dict[str, Any], path: Path) -> None:
    """The tables of ``results.json`` as markdown, with the command that made them."""
    p = res["params"]
    lines = [
        "# Evidence: does tactile sensing help the tiny MiTaS policy in the sim?",
        "",
        f"Task `{TASK}`, {p['train_episodes']} training episodes (of which "
        f"{p['val_fraction']:.0%} are held out for the validation loss), {p['heldout']} held-out "
        f"episodes for the offline metrics, tiny preset, {p['steps']} steps at batch "
        f"{p['batch_size']} (lr {p['lr_policy']:g}/{p['lr_encoder']:g}), seed {p['seed']}, "
        f"{p['rollouts']} closed-loop rollouts per model on the same reset seeds "
        f"(n_act {p['n_act']}). Machine: {p['machine']}. Status: **{res['status']}**.",
        "",
        "Reproduce (one command; "
        + (
            f"{res['timings']['total'] / 60:.0f} min here"
            if "total" in res.get("timings", {})
            else "about 25 min on a shared 2-core CPU"
        )
        + "; `--reuse` keeps finished runs and rollouts):",
        "",
        "```",
        res["command"],
        "```",
        "",
    ]
    off = res.get("offline", {})
    if off:
        base = res.get("mean_baseline", {}).get("mse_normalised", {})
        v_only = off.get("V", {}).get("mse_normalised", {})
        lines += [
            "## Held-out action MSE (normalised units, [-1, 1]; lower is better)",
            "",
            "| predictor | " + " | ".join(DIMS) + " | mean | vs mean action | vs V |",
            "|---|" + "---|" * (len(DIMS) + 3),
        ]
        rows = ([("mean action (train stats)", base)] if base else []) + [
            (f"tiny {k}", v["mse_normalised"]) for k, v in off.items()
        ]
        rows += [
            (f"tiny {k}, decoded from x0 = 0", v["mse_normalised_zero_noise"])
            for k, v in off.items()
            if "mse_normalised_zero_noise" in v
        ]
        b_avg = float(np.mean(list(base.values()))) if base else float("nan")
        v_avg = float(np.mean(list(v_only.values()))) if v_only else float("nan")
        v_zero = off.get("V", {}).get("mse_normalised_zero_noise", {})
        z_avg = float(np.mean(list(v_zero.values()))) if v_zero else float("nan")
        for name, m in rows:
            ref = z_avg if name.endswith("x0 = 0") else v_avg
            avg = float(np.mean(list(m.values())))
            lines.append(
                f"| {name} | "
                + " | ".join(_fmt(m[d]) for d in DIMS)
                + f" | {_fmt(avg)} | {avg / b_avg:.2f}× | {avg / ref:.2f}× |"
            )
        lines.append("")
    sim = res.get("closed_loop", {})
    if sim:
        lines += [
            f"## Closed-loop success on `{TASK}` (95 % Wilson interval)",
            "",
            "| policy | successes | rate | 95 % CI | entered | max depth mm | abs yaw err ° "
            "| yaw err / in-hand yaw | rim catches | steps |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        exp = res.get("expert_success_heldout")
        if exp:
            lines.append(
                f"| expert (privileged, held-out recordings) | {exp[0]}/{exp[1]} | "
                f"{exp[0] / exp[1]:.0%} | | | | | | | |"
            )
        for k, v in sim.items():
            lo, hi = v["ci95"]
            lines.append(
                f"| tiny {k} | {v['successes']}/{v['episodes']} | {v['success_rate']:.0%} | "
                f"[{lo:.0%}, {hi:.0%}] | {v.get('entered_fraction', float('nan')):.0%} | "
                f"{v.get('max_depth_mm_mean', float('nan')):.2f} | "
                f"{v.get('abs_yaw_error_deg_mean', float('nan')):.1f} | "
                f"{v.get('yaw_error_vs_in_hand_yaw_slope', float('nan')):.2f} | "
                f"{v.get('rim_catches_mean', float('nan')):.1f} | "
                f"{v.get('steps_mean', float('nan')):.0f} |"
            )
        lines.append("")
    curves = res.get("curves", {})
    if curves:
        lines += [
            "## Training",
            "",
            "| model | first loss block | last loss block | val losses | samples/s | train s |",
            "|---|---|---|---|---|---|",
        ]
        for k, c in curves.items():
            vals = ", ".join(f"{v:.3f}" for v in c["val_loss"])
            lines.append(
                f"| {k} | {c['train_loss'][0]:.3f} | {c['train_loss'][-1]:.3f} | {vals} | "
                f"{c['median_samples_per_s'][0]:.0f} | {res['timings'].get('train_' + k, 0):.0f} |"
            )
        lines += ["", "![loss curves](loss_curves.png)", ""]
    if res.get("notes"):
        lines += ["## Reading", "", *res["notes"], ""]
    if (path.parent / "ANALYSIS.md").exists():
        lines += ["Interpretation and caveats: [ANALYSIS.md](ANALYSIS.md).", ""]
    path.write_text("\n".join(lines))


def _record(folder: Path, episodes: int, seed: int) -> list[int]:
    """Record ``episodes`` expert episodes into ``folder`` (kept when a previous run of the same
    seed made them); [successes, episodes]."""
    from mitas_data.episode import EpisodeReader
    from mitas_data.sim import record_sim

    files = sorted(folder.glob("*.mcap"))
    stamp = folder / "dataset_seed.txt"
    if len(files) == episodes and stamp.exists() and stamp.read_text() == str(seed):
        wins = 0
        for f in files:
            with EpisodeReader(f) as ep:
                wins += bool(ep.success)
        return [wins, episodes]
    rec = record_sim(folder, task=TASK, episodes=episodes, seed=seed, overwrite=True)
    stamp.write_text(str(seed))
    return [sum(bool(r.success) for r in rec), len(rec)]


def rollout_summary(rollouts: list[dict[str, Any]]) -> dict[str, float]:
    """How the rollouts ended, beyond success: means over rollouts of the task's metrics."""

    def mean(key: str, f: Any = float) -> float:
        vals = [f(r[key]) for r in rollouts if key in r]
        return float(np.mean(vals)) if vals else float("nan")

    ye = [float(r["yaw_error_deg"]) for r in rollouts if "yaw_error_deg" in r]
    ih = [float(r["in_hand_yaw_deg"]) for r in rollouts if "in_hand_yaw_deg" in r]
    # final yaw error against the reset's in-hand yaw: 1 = ignores it, 0 = compensates it
    slope = float(np.polyfit(ih, ye, 1)[0]) if len(ye) == len(ih) > 2 else float("nan")
    return {
        "yaw_error_vs_in_hand_yaw_slope": slope,
        "steps_mean": mean("steps"),
        "max_depth_mm_mean": mean("max_depth_mm"),
        "entered_fraction": mean("max_depth_mm", lambda v: float(v) > 0),
        "abs_yaw_error_deg_mean": mean("yaw_error_deg", lambda v: abs(float(v))),
        "rim_catches_mean": mean("rim_catches"),
    }


def _trained(run: Path, cfg: Any) -> bool:
    """Whether ``run`` holds a finished run of exactly ``cfg``."""
    from mitas_data.training.checkpoint import latest_checkpoint

    cfg_path = run / "config.json"
    if not cfg_path.exists() or json.loads(cfg_path.read_text()) != cfg.to_dict():
        return False
    metrics = run / "metrics.jsonl"
    if latest_checkpoint(run) is None or not metrics.exists():
        return False
    last = metrics.read_text().strip().splitlines()[-1]
    return bool(json.loads(last)["step"] == cfg.steps)


def reading(res: dict[str, Any]) -> list[str]:
    """Plain statements of what the numbers show (no interpretation beyond the intervals)."""
    notes = []
    base = res.get("mean_baseline", {}).get("mse_normalised")
    off = res.get("offline", {})
    if base and off:
        b = float(np.mean(list(base.values())))
        for k, v in off.items():
            sampled = float(np.mean(list(v["mse_normalised"].values())))
            zero = float(np.mean(list(v.get("mse_normalised_zero_noise", {"-": np.nan}).values())))
            notes.append(
                f"- {k}: held-out MSE {sampled:.4f} with a random flow sample "
                f"({sampled / b:.2f}× the mean-action predictor's {b:.4f}), "
                f"{zero:.4f} decoding from x0 = 0 ({zero / b:.2f}×)."
            )
    ref = off.get("V", {}).get("zero_noise_per_episode")
    for k, v in off.items():
        mine = v.get("zero_noise_per_episode")
        if k == "V" or not ref or not mine:
            continue
        better = sum(a < b for a, b in zip(mine, ref, strict=True))
        notes.append(
            f"- {k} vs V, decoded from x0 = 0, per held-out episode: lower MSE on "
            f"{better}/{len(ref)} episodes."
        )
    sim = res.get("closed_loop", {})
    if len(sim) > 1 and "V" in sim:
        lo_v, hi_v = sim["V"]["ci95"]
        for k, v in sim.items():
            if k == "V":
                continue
            lo, hi = v["ci95"]
            overlap = not (lo > hi_v or hi < lo_v)
            verdict = "overlap (no significant difference at this N)" if overlap else "differ"
            notes.append(
                f"- closed loop {k} {v['successes']}/{v['episodes']} vs V "
                f"{sim['V']['successes']}/{sim['V']['episodes']}: the 95 % intervals "
                + verdict
                + "."
            )
    return notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/evidence"))
    ap.add_argument("--work", type=Path, default=Path("runs/evidence"))
    ap.add_argument("--train-episodes", type=int, default=40)
    ap.add_argument("--heldout", type=int, default=10)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--rollouts", type=int, default=30)
    ap.add_argument("--n-act", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0, help="seeds the episodes and the rollouts")
    ap.add_argument("--train-seed", type=int, default=None, help="training seed (default --seed)")
    ap.add_argument("--sensors", default=",".join(SENSOR_SETS))
    ap.add_argument(
        "--reuse", action="store_true", help="keep finished runs and rollouts of the same options"
    )
    ap.add_argument(
        "--threads", type=int, default=1, help="torch threads (1: fastest on a shared 2-core box)"
    )
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import torch

    torch.set_num_threads(args.threads)
    from mitas_cli.pipeline import DEMO_TRAIN_OPTIONS
    from mitas_data.evaluation.closed_loop import evaluate_sim
    from mitas_data.evaluation.offline import evaluate_offline
    from mitas_data.evaluation.runs import load_run
    from mitas_data.training.config import TrainConfig
    from mitas_data.training.loop import train

    out, work = args.out, args.work
    out.mkdir(parents=True, exist_ok=True)
    previous: dict[str, float] = {}
    if args.reuse and (out / "results.json").exists():
        previous = json.loads((out / "results.json").read_text()).get("timings", {})
    train_seed = args.seed if args.train_seed is None else args.train_seed
    options = {**DEMO_TRAIN_OPTIONS, "steps": args.steps, "seed": train_seed}
    options.update(val_fraction=0.1, val_every=max(1, args.steps // 6))
    options.update(checkpoint_every=args.steps)
    res: dict[str, Any] = {
        "status": "running",
        "command": "PYTHONPATH=. nice -n 10 .venv/bin/python examples/evidence.py "
        + " ".join(a for a in (argv if argv is not None else sys.argv[1:]) if a != "--reuse"),
        "params": {
            "task": TASK,
            "train_episodes": args.train_episodes,
            "heldout": args.heldout,
            "steps": args.steps,
            "rollouts": args.rollouts,
            "n_act": args.n_act,
            "seed": args.seed,
            "train_seed": train_seed,
            "threads": args.threads,
            "machine": f"{os.cpu_count()} CPU cores, torch {torch.__version__}, "
            f"{args.threads} torch thread(s)",
            **{k: options[k] for k in ("batch_size", "lr_policy", "lr_encoder", "val_fraction")},
        },
        "timings": {},
    }

    def save() -> None:
        (out / "results.json").write_text(json.dumps(res, indent=2, default=_plain))
        write_readme(res, out / "README.md")

    t0 = time.perf_counter()
    train_dir, held_dir = work / "episodes" / "train", work / "episodes" / "heldout"
    _log(f"recording {args.train_episodes} + {args.heldout} episodes")
    res["expert_success_train"] = _record(train_dir, args.train_episodes, args.seed)
    res["expert_success_heldout"] = _record(held_dir, args.heldout, args.seed + 100_003)
    res["timings"]["record"] = time.perf_counter() - t0
    if args.reuse and "record" in previous:
        res["timings"]["record"] = previous["record"]
    save()
    held_files = sorted(held_dir.glob("*.mcap"))
    res["offline"], res["closed_loop"], res["curves"] = {}, {}, {}
    for sensors in args.sensors.split(","):
        run = work / f"run_{sensors.replace('+', '')}"
        cfg = TrainConfig.from_dict({**options, "sensors": sensors})
        t = time.perf_counter()
        if args.reuse and _trained(run, cfg):
            _log(f"reusing the trained {sensors} run {run}")
            res["timings"][f"train_{sensors}"] = previous.get(f"train_{sensors}", float("nan"))
        else:
            _log(f"training {sensors} for {args.steps} steps")
            train([train_dir], run, cfg, force=True)
            res["timings"][f"train_{sensors}"] = time.perf_counter() - t
        res["curves"][sensors] = loss_curve(run)
        res.setdefault("parameters", {})[sensors] = load_run(run).policy.count_parameters()
        plot_curves(res["curves"], out / "loss_curves.png")
        if "mean_baseline" not in res:
            res["mean_baseline"] = mean_action_mse(run, held_files)
        t = time.perf_counter()
        _log(f"offline eval {sensors}")
        off = evaluate_offline(run, held_files, seed=args.seed, out=run / "eval_offline.json")
        res["offline"][sensors] = {
            "windows": off.windows,
            "mse_normalised": off.normalised,
            "mse_physical": off.physical,
        }
        zero, per_episode = zero_noise_mse(run, held_files)
        res["offline"][sensors]["mse_normalised_zero_noise"] = zero
        res["offline"][sensors]["zero_noise_per_episode"] = per_episode
        res["timings"][f"offline_{sensors}"] = time.perf_counter() - t
        save()
        res["notes"] = reading(res)
        save()
        if args.rollouts <= 0:
            continue
        t = time.perf_counter()
        _log(f"rollouts {sensors}: offline mse {np.mean(list(off.normalised.values())):.4f}")
        stamp = {"episodes": args.rollouts, "seed": args.seed + 7, "n_act": args.n_act}
        summary, stamp_path = run / "eval_sim" / "eval_sim.json", run / "eval_sim" / "stamp.json"
        if (
            args.reuse
            and summary.exists()
            and stamp_path.exists()
            and (json.loads(stamp_path.read_text()) == stamp)
        ):
            _log(f"reusing the rollouts of {sensors}")
            js = json.loads(summary.read_text())
            res["timings"][f"rollouts_{sensors}"] = previous.get(f"rollouts_{sensors}", 0.0)
        else:
            evaluate_sim(
                run,
                task=TASK,
                episodes=args.rollouts,
                out=run / "eval_sim",
                seed=args.seed + 7,
                n_act=args.n_act,
                overwrite=True,
            )
            stamp_path.write_text(json.dumps(stamp))
            js = json.loads(summary.read_text())
            res["timings"][f"rollouts_{sensors}"] = time.perf_counter() - t
        js.update(rollout_summary(js.pop("rollouts")))
        res["closed_loop"][sensors] = js
        _log(f"{sensors}: {js['successes']}/{js['episodes']} successes")
        res["notes"] = reading(res)
        save()
    res["status"] = "complete"
    stages = [v for k, v in res["timings"].items() if k != "total"]
    res["timings"]["total"] = float(np.nansum(stages)) if args.reuse else time.perf_counter() - t0
    save()
    _log(f"done in {res['timings']['total']:.0f} s; results in {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
