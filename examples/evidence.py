"""The sensor ablation in the sim: MiTaS policies trained by ``mitas train`` on V, V+G, V+G+E
and co-trained V+G, each measured closed-loop by ``mitas eval --sim``.

One command (about 70 minutes on a 2-core CPU for V, V+G and V+G+E, two jobs at 1 torch
thread; the table of docs/evidence/key_insertion-dart)::

    PYTHONPATH=. .venv/bin/python examples/evidence.py --task key_insertion \
        --noise-mm 0.2 --noise-deg 0.3 --train-episodes 400 --heldout 30 --steps 2500 \
        --variants V,V+G,V+G+E

Every stage is one of the project's own commands, run as a subprocess (``--jobs`` at a time,
each with ``--threads 1``), so the table is what a user gets from the same commands:

1. ``mitas record`` the training demonstrations, in pieces of :data:`PIECE` episodes whose
   reset seeds are ``seed + k * 500000`` (never reused below), and ``--heldout`` more episodes
   (seed ``seed + 100003``) for the offline metrics and the probe;
2. ``mitas train`` once per variant with the recipe ``--config`` (``examples/train_evidence.toml``),
   the same training seed for all;
3. ``mitas eval RUN --sim`` on ``--rollouts`` resets from seed ``seed + 777000`` (the same resets
   for every variant, none of them a training reset), ``mitas eval RUN --data`` on the held-out
   episodes, and ``mitas probe RUN --data`` (how well each sensor's features give the in-hand
   pose);
4. each run's newest checkpoint is copied, weights and metadata only, to
   ``OUT/<task>/<variant>/`` with its metrics and results, so that
   ``mitas eval OUT/<task>/<variant> --sim --episodes N --seed S`` reproduces the rate.

Writes ``OUT/<task>/results.json`` (after every stage, so a partial run still reports),
``README.md`` (the tables) and ``loss_curves.png``. ``--reuse`` keeps finished recordings, runs
and evaluations of the same options; work files go under ``--work``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

#: Variant name -> (deployed sensor set, co-trained with Evetac).
VARIANTS: dict[str, tuple[str, bool]] = {
    "V": ("V", False),
    "V+G": ("V+G", False),
    "V+G+E": ("V+G+E", False),
    "V+G-cotrain": ("V+G", True),
}
#: The variants ``--warm-from`` starts from another one's weights (the ones that read Evetac).
WARM_TARGETS = ("V+G+E", "V+G-cotrain")
#: Rough relative training cost per step (measured on one thread), to start the longest first.
COST = {"V": 1.0, "V+G": 2.0, "V+G+E": 4.0, "V+G-cotrain": 3.0}
PIECE = 200  # episodes per recording job
DAGGER_MIXES = (0.0, 0.5)  # expert mix of each half of a DAgger round's rollouts
DAGGER_SEED = 600_000  # DAgger rollouts of round r, half k: seed + 600000 + 20000 (r-1) + 10000 k
DIMS = ("dx", "dy", "dz", "dyaw")
_print_lock = threading.Lock()


def _log(msg: str) -> None:
    with _print_lock:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _mitas(args: Sequence[Any], log: Path) -> float:
    """Run ``mitas ARGS`` (this interpreter's package), output to ``log``; seconds taken."""
    cmd = [sys.executable, "-c", "from mitas_cli.main import main; main()", *map(str, args)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t = time.perf_counter()
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as fh:
        fh.write("$ mitas " + " ".join(map(str, args)) + "\n")
        fh.flush()
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env).returncode
    if rc != 0:
        raise RuntimeError(f"mitas {' '.join(map(str, args[:2]))} failed (exit {rc}); see {log}")
    return time.perf_counter() - t


def loss_curve(run: Path) -> dict[str, list[float]]:
    """Training loss (mean per block of steps) and validation losses from ``metrics.jsonl``."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    losses = np.array([r["loss"] for r in rows])
    block = max(1, len(losses) // 40)
    n = len(losses) // block * block
    means = losses[:n].reshape(-1, block).mean(axis=1) if n else losses
    val = [(r["step"], r["val_loss"]) for r in rows if "val_loss" in r]
    sps = [r["samples_per_s"] for r in rows[1:] if "samples_per_s" in r] or [0.0]
    batch = json.loads((run / "config.json").read_text())["batch_size"]
    train_s = sum(batch / r["samples_per_s"] for r in rows if r.get("samples_per_s"))
    return {
        "block_steps": [float(block * (i + 1)) for i in range(len(means))],
        "train_loss": [float(v) for v in means],
        "val_steps": [float(s) for s, _ in val],
        "val_loss": [float(v) for _, v in val],
        "median_samples_per_s": [float(np.median(sps))],
        "train_s": [float(train_s)],  # from the per-step rates: the time spent in steps
    }


def plot_curves(curves: dict[str, dict[str, list[float]]], path: Path) -> None:
    """Loss curves of every variant as a PNG drawn with OpenCV (log loss axis)."""
    import cv2

    w, h, pad = 760, 440, 56
    img = np.full((h, w, 3), 255, np.uint8)
    colours = {"V": (200, 80, 0), "V+G": (0, 150, 0), "V+G+E": (0, 0, 220)}
    colours["V+G-cotrain"] = (160, 0, 160)
    xs = [x for c in curves.values() for x in c["block_steps"] + c["val_steps"]]
    ys = [y for c in curves.values() for y in c["train_loss"] + c["val_loss"]]
    if not xs:
        return
    x_max = max(xs)
    y_lo, y_hi = float(np.log10(max(min(ys), 1e-6))), float(np.log10(max(max(ys), 1e-6)))
    y_hi = y_hi if y_hi > y_lo else y_lo + 1

    def pt(x: float, y: float) -> tuple[int, int]:
        ly = float(np.log10(max(y, 1e-6)))
        return (
            int(pad + (w - 2 * pad) * x / x_max),
            int(h - pad - (h - 2 * pad) * (ly - y_lo) / (y_hi - y_lo)),
        )

    cv2.rectangle(img, (pad, pad), (w - pad, h - pad), (0, 0, 0), 1)
    for frac in (0.0, 0.5, 1.0):
        y = float(10 ** (y_lo + frac * (y_hi - y_lo)))
        cv2.putText(img, f"{y:.3f}", (2, pt(0, y)[1] + 4), 0, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"step {int(x_max)}", (w - pad - 70, h - pad + 18), 0, 0.4, (0, 0, 0), 1)
    title = "flow-matching loss, log scale (solid: train, dots: validation)"
    cv2.putText(img, title, (pad, pad - 14), 0, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for k, (name, c) in enumerate(curves.items()):
        col = colours.get(name, (90, 90, 90))
        line = [pt(x, y) for x, y in zip(c["block_steps"], c["train_loss"], strict=True)]
        for a, b in itertools.pairwise(line):
            cv2.line(img, a, b, col, 2, cv2.LINE_AA)
        for x, y in zip(c["val_steps"], c["val_loss"], strict=True):
            cv2.circle(img, pt(x, y), 4, col, -1, cv2.LINE_AA)
        cv2.putText(img, name, (w - pad - 110, pad + 20 + 18 * k), 0, 0.5, col, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def rollout_summary(rollouts: list[dict[str, Any]]) -> dict[str, float]:
    """How the rollouts ended, beyond success: means over rollouts of the task's metrics."""

    def mean(key: str, f: Any = float) -> float:
        vals = [f(r[key]) for r in rollouts if key in r]
        return float(np.mean(vals)) if vals else float("nan")

    ye = [float(r["yaw_error_deg"]) for r in rollouts if "yaw_error_deg" in r]
    ih = [float(r["in_hand_yaw_deg"]) for r in rollouts if "in_hand_yaw_deg" in r]
    # final yaw error against the reset's in-hand yaw: 1 = ignores it, 0 = compensates it
    slope = float(np.polyfit(ih, ye, 1)[0]) if len(ye) == len(ih) > 2 else float("nan")
    out = {
        "yaw_error_vs_in_hand_yaw_slope": slope,
        "steps_mean": mean("steps"),
        "max_depth_mm_mean": mean("max_depth_mm"),
        "abs_yaw_error_deg_mean": mean("yaw_error_deg", lambda v: abs(float(v))),
        "rim_catches_mean": mean("rim_catches"),
        # share of rollouts whose key tip entered the keyway at all (max depth > 0)
        "entered_fraction": mean("max_depth_mm", lambda v: float(float(v) > 0.0)),
    }
    if any("coverage" in r for r in rollouts):  # wiping
        out |= {
            "coverage_mean": mean("coverage"),
            "slipped_out_fraction": mean("slipped_out", lambda v: float(v == "true")),
            "in_hand_slip_deg_mean": mean("in_hand_slip_deg"),
            "max_force_n_mean": mean("max_force_n"),
        }
    return out


#: closed-loop table columns per task beyond success: (header, rollout_summary key, format)
TASK_COLUMNS: dict[str, list[tuple[str, str, str]]] = {
    "key_insertion": [
        ("entered keyway", "entered_fraction", "{:.0%}"),
        ("abs yaw err °", "abs_yaw_error_deg_mean", "{:.1f}"),
        ("yaw err / in-hand yaw", "yaw_error_vs_in_hand_yaw_slope", "{:.2f}"),
        ("rim catches", "rim_catches_mean", "{:.2f}"),
        ("steps", "steps_mean", "{:.0f}"),
    ],
    "wiping": [
        ("line wiped", "coverage_mean", "{:.0%}"),
        ("slipped out", "slipped_out_fraction", "{:.0%}"),
        ("in-hand slip °", "in_hand_slip_deg_mean", "{:.2f}"),
        ("max force N", "max_force_n_mean", "{:.1f}"),
        ("steps", "steps_mean", "{:.0f}"),
    ],
}


def _count(folder: Path) -> int:
    return len(list(folder.glob("*.mcap"))) if folder.is_dir() else 0


def _expected_config(
    recipe: Path,
    sensors: str,
    cotrain: bool,
    steps: int | None,
    seed: int,
    init_from: Path | None = None,
) -> Any:
    """The TrainConfig ``mitas train --config recipe`` resolves for one variant."""
    from mitas_data.training.config import TrainConfig

    given: dict[str, Any] = {"sensors": sensors, "cotrain": cotrain, "seed": seed}
    if steps is not None:
        given["steps"] = steps
    if init_from is not None:
        given["init_from"] = str(init_from)
    return TrainConfig.from_toml(recipe, **given)


def warm_config(recipe: Path, source: Path) -> Any:
    """The TrainConfig a warm-start recipe resolves to for runs that start from ``source``
    (a frozen one, ``freeze_copied``, is refused without its source)."""
    return _expected_config(recipe, "V+G+E", False, None, 0, source)


def _describe(m: Any) -> str:
    """The measured model in words, fusion layers included (the tiny preset has none)."""
    fusion = (
        f"{m.fusion_depth} fusion layer(s)"
        if m.fusion_depth
        else "no fusion layers (fusion_depth 0: the DiT head cross-attends to every sensor's "
        "stem tokens directly)"
    )
    prior = (
        "; mean prior (the chunk = a linear readout of each sensor's pooled token grid + a "
        "flow-matched residual, mitas_data/model/prior.py)"
        if m.mean_prior
        else ""
    )
    compand = (
        f"; action chunk companded (action_power {m.action_power:g}: the head models "
        f"sign(a)|a|^{m.action_power:g} of the normalised chunk a)"
        if m.action_power != 1.0
        else ""
    )
    grasp = (
        f"; **privileged grasp read-out** (a linear layer predicts the sim's recorded "
        f"{', '.join(m.grasp_targets)} from the mean conditioning token, its MSE weighted "
        f"{m.grasp_weight:g} beside the policy loss: labels a real rig does not have, so not "
        "plain behaviour cloning and not the paper's comparison)"
        if m.grasp_targets
        else ""
    )
    return (
        f"MiTaS, tiny preset: width {m.dim}, {m.heads} heads, DiT depth {m.depth}, "
        + fusion
        + prior
        + compand
        + grasp
    )


def _trained(run: Path, cfg: Any) -> bool:
    """Whether ``run`` holds a finished run of exactly ``cfg``."""
    from mitas_data.training.checkpoint import latest_checkpoint
    from mitas_data.training.loop import config_diff

    cfg_path, metrics = run / "config.json", run / "metrics.jsonl"
    if not cfg_path.exists() or config_diff(json.loads(cfg_path.read_text()), cfg):
        return False
    if latest_checkpoint(run) is None or not metrics.exists():
        return False
    return bool(json.loads(metrics.read_text().strip().splitlines()[-1])["step"] == cfg.steps)


def _weights_id(run: Path) -> str:
    """sha256 of the run's newest checkpoint weights: a measurement stamped with it is reused
    only for the very policy it measured (a retrained run invalidates it)."""
    import hashlib

    from mitas_data.training.checkpoint import latest_checkpoint

    ckpt = latest_checkpoint(run)
    if ckpt is None:
        return ""
    return hashlib.sha256((ckpt / "model.safetensors").read_bytes()).hexdigest()


def _stamped(path: Path, stamp: dict[str, Any]) -> bool:
    s = path.with_name(path.name + ".stamp.json")
    return path.exists() and s.exists() and json.loads(s.read_text()) == stamp


def _stamp(path: Path, stamp: dict[str, Any]) -> None:
    path.with_name(path.name + ".stamp.json").write_text(json.dumps(stamp))


def write_readme(res: dict[str, Any], path: Path) -> None:
    """The tables of ``results.json`` as markdown, with the command that made them."""
    p = res["params"]
    total = res.get("timings", {}).get("total")
    estimated = res.get("timings", {}).get("total_estimated")
    lines = [
        f"# Sensor ablation in the sim: `{p['task']}`",
        "",
        f"Model: {p['model']}. Trained by `mitas train` with "
        f"[`{p['recipe']}`]({os.path.relpath(p['recipe_path'], path.parent)}) on "
        f"{p['train_episodes']} expert demonstrations (reset seeds {p['train_seeds']}; "
        f"{p['val_fraction']:.0%} of them held out for the validation loss), {p['steps']} steps at "
        f"batch {p['batch_size']}, lr {p['lr_policy']:g} (head) / {p['lr_encoder']:g} (encoder), "
        f"training seed {p['train_seed']}. Closed loop: `mitas eval RUN --sim` on "
        f"{p['rollouts']} resets from seed {p['rollout_seed']} (the same for every variant, none "
        f"used in training), n_act {p['n_act']}, K = 10 Euler steps. Machine: {p['machine']}. "
        f"Status: **{res['status']}**.",
        "",
    ]
    if p.get("warm"):
        w = p["warm"]
        lines += [
            f"**Warm start** (`--warm-from {w['from']}`): {', '.join(w['variants'])} "
            f"{'begins' if len(w['variants']) == 1 else 'begin'} from the trained "
            f"{w['from']} run's weights (`mitas train --init-from`: every tensor of the same "
            "name and shape is copied, the stem centres with their count; Evetac's stem and "
            "embedding start fresh and its mean-prior readout at zero (mitas_data/training/warm.py)"
            + (
                "; the copied weights stay frozen, only the fresh ones train"
                if w.get("frozen")
                else ""
            )
            + f"), then {w['steps']} steps with [`{w['recipe']}`]"
            f"({os.path.relpath(w['recipe_path'], path.parent)}). Their training time in the "
            f"table is theirs alone: the {w['from']} run they start from is in its own row.",
            "",
        ]
    if p.get("experts"):
        who = "; ".join(f"`{st}`, push {mm} mm per step in the keyway" for st, mm in p["experts"])
        lines += [
            f"**Expert** (the demos' metadata: `expert_style`, `expert_push_mm`): {who}"
            + (
                "; `?`: the demos predate the key (style `feedback`, push 0.7 mm)"
                if any("?" in e for e in p["experts"])
                else ""
            )
            + ". See `KeyInsertion.expert_style` (mitas_data/sim/tasks/key_insertion.py).",
            "",
        ]
    if p.get("demo_noise"):
        n = p["demo_noise"]
        lines += [
            f"**Demonstrations with DART-style noise** (`mitas record --noise-mm {n['mm']:g} "
            f"--noise-deg {n['deg']:g}`): the expert's executed action is perturbed by Gaussian "
            f"noise (std {n['mm']:g} mm per axis, {n['deg']:g}° in yaw) while its own action is "
            "recorded, so the demos show corrections from slightly-off states. This uses the "
            "privileged expert beyond plain cloning of its clean path, and is reported apart "
            "from the plain-demo table.",
            "",
        ]
        if n.get("kick_rate"):
            lines += [
                f"**Kicks** (`--kick-rate {n['kick_rate']:g} --kick-mm {n['kick_mm']:g} "
                f"--kick-deg {n['kick_deg']:g}`): at each step, with probability "
                f"{n['kick_rate']:g}, one more perturbation of std {n['kick_mm']:g} mm (dy, dz) "
                f"and {n['kick_deg']:g}° (dyaw), so the demos show the expert recovering from "
                "clear lateral and yaw errors at every stage of the approach, not only in the "
                "first steps of an episode.",
                "",
            ]
        if n.get("aim_mm") or n.get("aim_deg"):
            lines += [
                f"**Aiming error** (`--aim-mm {n['aim_mm']:g} --aim-deg {n['aim_deg']:g}`): per "
                f"episode, one constant offset (std {n['aim_mm']:g} mm per step on dy, dz, "
                f"{n['aim_deg']:g}° on dyaw) is added to every executed action until the first "
                "contact, so the expert's servo meets the target misaligned (the rim catches the "
                "key) and the demos label the back-off and re-alignment that follows.",
                "",
            ]
        if n.get("late_steps"):
            lines += [
                f"**Late reaction** (`--late-steps {n['late_steps']:g}`): after each contact "
                f"onset the expert's last executed action is held for {n['late_steps']:g} "
                "control steps, so a key the rim has caught is pushed on into the rim and the "
                "demos label the expert's back-off from there."
                + (
                    " Only the onset's press is held (`--late-press`): no sideways or yaw "
                    "motion until the reaction."
                    if n.get("late_press")
                    else ""
                ),
                "",
            ]
    if p.get("dagger"):
        d = p["dagger"]
        lines += [
            f"**DAgger rows** (`--dagger {d['rounds']}`, {d['episodes']} rollouts per round): "
            "each variant's policy drives the sim (`mitas record --policy RUN`), half of the "
            "rollouts alone, half with the expert executing each step with probability 0.5, "
            "and every step is labelled with the privileged expert's action for the state the "
            "policy reached (Ross et al., 2011); a new run of the same recipe and sensors is "
            "trained on the demos plus every round's rollouts. This uses the privileged expert "
            "beyond cloning demonstrations: the `+DAgger` rows are not part of the paper's "
            "comparison.",
            "",
        ]
    lines += [
        "Reproduce (one command"
        + (f"; {total / 60:.0f} min here" if total else "")
        + (
            f"; about {estimated / 60:.0f} min here: the recording plus the stages' command "
            f"time shared by {p['jobs']} jobs, with other work on the machine"
            if estimated and not total
            else ""
        )
        + "; `--reuse` keeps finished stages):",
        "",
        "```",
        res["command"],
        "```",
        "",
    ]
    sim = res.get("closed_loop", {})
    cols = TASK_COLUMNS.get(res["params"].get("task", ""), TASK_COLUMNS["key_insertion"])
    if sim:
        lines += [
            "## Closed-loop success (95 % Wilson interval)",
            "",
            "| variant | successes | rate | 95 % CI | " + " | ".join(h for h, _, _ in cols) + " |",
            "|---|---|---|---|" + "---|" * len(cols),
        ]
        exp = res.get("expert_success")
        if exp:
            lines.append(
                f"| expert (privileged; training demos) | {exp[0]}/{exp[1]} | "
                f"{exp[0] / exp[1]:.0%} | |" + " |" * len(cols)
            )
        for k, v in sim.items():
            lo, hi = v["ci95"]
            lines.append(
                f"| {k} | {v['successes']}/{v['episodes']} | {v['success_rate']:.0%} | "
                f"[{lo:.0%}, {hi:.0%}] | "
                + " | ".join(f.format(v.get(key, float("nan"))) for _, key, f in cols)
                + " |"
            )
        lines.append("")
    off = res.get("offline", {})
    if off:
        lines += [
            f"## Held-out action MSE ({p['heldout']} episodes; normalised units, [-1, 1])",
            "",
            "| variant | " + " | ".join(DIMS) + " | mean |",
            "|---|" + "---|" * (len(DIMS) + 1),
        ]
        for k, m in off.items():
            vals = [m["mse_normalised"][d] for d in DIMS]
            lines.append(
                f"| {k} | " + " | ".join(f"{v:.4f}" for v in vals) + f" | {np.mean(vals):.4f} |"
            )
        lines.append("")
    probe = res.get("probe", {})
    if probe:
        lines += [
            "## Probe: is the in-hand pose in each sensor's features? (`mitas probe`)",
            "",
            "Ridge regression of each held-out episode's privileged in-hand pose, cross-validated "
            "over episodes: held-out R² (rms error) at the model input, after the sensor's stem, "
            "and in the conditioning tokens the head attends to.",
            "",
        ]
        from mitas_data.evaluation.probe import TARGETS

        first = next(iter(probe.values()))
        # the probed quantities and units of the task (TARGET_SETS; older reports: key insertion's)
        targets = first.get("targets") or TARGETS
        unit = {"deg": "°"}
        heads = [
            f"{t.removeprefix('in_hand_').rsplit('_', 1)[0]} ({unit.get(u, u)})"
            for t, u in targets.items()
        ]
        lines += [
            "| variant | sensor | level | " + " | ".join(heads) + " |",
            "|---|---|---|" + "---|" * len(heads),
        ]
        for k, rep in probe.items():
            for sensor, levels in rep["scores"].items():
                for level, by_t in levels.items():
                    cells = [f"{by_t[t]['r2']:.2f} ({by_t[t]['rms']:.2f})" for t in targets]
                    lines.append(f"| {k} | {sensor} | {level} | " + " | ".join(cells) + " |")
        lines.append("")
    curves = res.get("curves", {})
    if curves:
        lines += [
            "## Training",
            "",
            "| variant | parameters | first loss block | last loss block | validation losses "
            "| samples/s (median) | minutes in steps |",
            "|---|---|---|---|---|---|---|",
        ]
        for k, c in curves.items():
            val_s = ", ".join(f"{v:.3f}" for v in c["val_loss"])
            lines.append(
                f"| {k} | {res.get('parameters', {}).get(k, 0):,} | {c['train_loss'][0]:.3f} | "
                f"{c['train_loss'][-1]:.3f} | {val_s} | {c['median_samples_per_s'][0]:.0f} | "
                f"{c['train_s'][0] / 60:.0f} |"
            )
        lines += ["", "![loss curves](loss_curves.png)", ""]
    if res.get("notes"):
        lines += ["## Reading", "", *res["notes"], ""]
    analysis = path.parent / "ANALYSIS.md"
    if analysis.exists():
        lines += [
            "Interpretation, caveats and the measurements behind the recipe: "
            "[ANALYSIS.md](ANALYSIS.md).",
            "",
        ]
    path.write_text("\n".join(lines))


def reading(res: dict[str, Any]) -> list[str]:
    """Plain statements of what the intervals show."""
    notes = []
    sim = res.get("closed_loop", {})
    for a, b in itertools.combinations(sim, 2):
        (lo_a, hi_a), (lo_b, hi_b) = sim[a]["ci95"], sim[b]["ci95"]
        if lo_a > hi_b or lo_b > hi_a:
            hi_name, lo_name = (a, b) if lo_a > hi_b else (b, a)
            verdict = f"do not overlap: {hi_name} is above {lo_name}"
        else:
            verdict = "overlap (no significant difference at this N)"
        notes.append(f"- {a} vs {b}: the 95 % intervals " + verdict + ".")
    return notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="key_insertion")
    ap.add_argument("--out", type=Path, default=Path("docs/evidence"))
    ap.add_argument("--work", type=Path, default=Path("runs/evidence"))
    ap.add_argument(
        "--name",
        default=None,
        help="results folder under --out (default: TASK, TASK-dart or TASK-kicks, as the work "
        "folder under --work)",
    )
    ap.add_argument("--config", type=Path, default=Path("examples/train_evidence.toml"))
    ap.add_argument("--train-episodes", type=int, default=600)
    ap.add_argument("--heldout", type=int, default=50)
    ap.add_argument("--steps", type=int, default=None, help="override the recipe's steps")
    ap.add_argument("--rollouts", type=int, default=50)
    ap.add_argument("--n-act", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0, help="seeds the recordings and the rollouts")
    ap.add_argument("--train-seed", type=int, default=0)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument(
        "--warm-from",
        default=None,
        metavar="VARIANT",
        help="warm start: V+G+E (and V+G-cotrain) begin from this variant's trained weights "
        "(mitas train --init-from), with the recipe --warm-config and its steps (--steps does "
        "not apply to them); they start once that variant has trained",
    )
    ap.add_argument(
        "--warm-config",
        type=Path,
        default=Path("examples/train_evidence_warm.toml"),
        help="the recipe of the warm-started variants",
    )
    ap.add_argument("--jobs", type=int, default=2, help="commands run at once (1 thread each)")
    ap.add_argument("--reuse", action="store_true", help="keep finished stages of same options")
    ap.add_argument(
        "--noise-mm",
        type=float,
        default=0.0,
        help="DART-style demos: noise std on the expert's executed dx, dy, dz (mm); the "
        "results go to OUT/<task>-dart",
    )
    ap.add_argument("--noise-deg", type=float, default=0.0, help="the same for dyaw (degrees)")
    ap.add_argument(
        "--kicks",
        default="",
        metavar="RATE,MM,DEG",
        help="rare large perturbations of the demos (mitas record --kick-rate/--kick-mm/"
        "--kick-deg); the results go to OUT/<task>-kicks",
    )
    ap.add_argument(
        "--aim",
        default="",
        metavar="MM,DEG",
        help="a first-approach aiming error in the demos (mitas record --aim-mm/--aim-deg)",
    )
    ap.add_argument(
        "--late-steps",
        type=int,
        default=0,
        help="a late reaction to touch in the demos (mitas record --late-steps)",
    )
    ap.add_argument(
        "--late-press",
        action="store_true",
        help="hold only the press in the late reaction (mitas record --late-press)",
    )
    ap.add_argument(
        "--expert-push-mm",
        type=float,
        default=None,
        help="the expert's advance per step in contact (mitas record --expert-push-mm; "
        "key_insertion default 2.0)",
    )
    ap.add_argument(
        "--dagger",
        type=int,
        default=0,
        metavar="ROUNDS",
        help="after each variant, ROUNDS of DAgger: its policy's rollouts labelled by the "
        "privileged expert (mitas record --policy), then a new run on demos + all rollouts; "
        "reported as separate rows (VARIANT+DAgger), never mixed into the plain table",
    )
    ap.add_argument(
        "--dagger-episodes", type=int, default=120, help="expert-labelled rollouts per round"
    )
    args = ap.parse_args(argv)
    kicks = [float(x) for x in args.kicks.split(",")] if args.kicks else []
    if kicks and len(kicks) != 3:
        ap.error("--kicks takes RATE,MM,DEG")
    aim = [float(x) for x in args.aim.split(",")] if args.aim else []
    if aim and len(aim) != 2:
        ap.error("--aim takes MM,DEG")
    dart = args.noise_mm > 0 or args.noise_deg > 0 or bool(kicks) or bool(aim)
    dart = dart or args.late_steps > 0
    noise_args: list[Any] = (
        ["--noise-mm", args.noise_mm, "--noise-deg", args.noise_deg] if dart else []
    )
    demo_noise: dict[str, float] | None = (
        {"mm": args.noise_mm, "deg": args.noise_deg} if dart else None
    )
    if kicks:
        noise_args += ["--kick-rate", kicks[0], "--kick-mm", kicks[1], "--kick-deg", kicks[2]]
        demo_noise = {**(demo_noise or {}), "kick_rate": kicks[0], "kick_mm": kicks[1]}
        demo_noise["kick_deg"] = kicks[2]
    if aim:
        noise_args += ["--aim-mm", aim[0], "--aim-deg", aim[1]]
        demo_noise = {**(demo_noise or {}), "aim_mm": aim[0], "aim_deg": aim[1]}
    if args.late_steps > 0:
        noise_args += ["--late-steps", args.late_steps]
        demo_noise = {**(demo_noise or {}), "late_steps": args.late_steps}
        if args.late_press:
            noise_args += ["--late-press"]
            demo_noise["late_press"] = 1.0
    expert_args: list[Any] = (
        [] if args.expert_push_mm is None else ["--expert-push-mm", args.expert_push_mm]
    )
    import torch

    from mitas_data.training.checkpoint import copy_for_inference

    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; choose from {list(VARIANTS)}")
    warm = {v for v in variants if v in WARM_TARGETS} if args.warm_from else set()
    if args.warm_from and args.warm_from not in variants:
        ap.error(f"--warm-from {args.warm_from}: not one of --variants")
    if args.warm_from in WARM_TARGETS:
        ap.error(f"--warm-from {args.warm_from}: it is warm-started itself")
    if warm and args.dagger:
        ap.error("--warm-from and --dagger together are not built")
    recipe = tomllib.loads(args.config.read_text())
    name = f"{args.task}-kicks" if kicks else f"{args.task}-dart" if dart else args.task
    out, work = args.out / (args.name or name), args.work / name
    out.mkdir(parents=True, exist_ok=True)
    previous: dict[str, Any] = {}
    if args.reuse and (out / "results.json").exists():
        previous = json.loads((out / "results.json").read_text())
    n_pieces = math.ceil(args.train_episodes / PIECE)
    pieces = [
        (work / "episodes" / "train" / f"seed_{args.seed + k * 500_000}", args.seed + k * 500_000)
        for k in range(n_pieces)
    ]
    sizes = [min(PIECE, args.train_episodes - k * PIECE) for k in range(n_pieces)]
    held = work / "episodes" / "heldout"
    rollout_seed = args.seed + 777_000
    cfg0 = _expected_config(args.config, "V+G+E", False, args.steps, args.train_seed)
    warm_cfg = warm_config(args.warm_config, work / "runs" / str(args.warm_from)) if warm else None
    res: dict[str, Any] = {
        "status": "running",
        "command": "PYTHONPATH=. .venv/bin/python examples/evidence.py "
        + " ".join(a for a in (argv if argv is not None else sys.argv[1:]) if a != "--reuse"),
        "params": {
            "task": args.task,
            "recipe": args.config.name,
            "recipe_path": str(args.config),  # as given, relative to the working folder
            "model": _describe(cfg0.model_config()),
            "train_episodes": args.train_episodes,
            "train_seeds": ", ".join(
                f"{s}–{s + n - 1}" for (_, s), n in zip(pieces, sizes, strict=True)
            ),
            "heldout": args.heldout,
            "heldout_seeds": f"{args.seed + 100_003}–{args.seed + 100_003 + args.heldout - 1}",
            "steps": cfg0.steps,
            "warm": {
                "from": args.warm_from,
                "variants": sorted(warm),
                "recipe": args.warm_config.name,
                "recipe_path": str(args.warm_config),
                "steps": warm_cfg.steps,
                "frozen": warm_cfg.freeze_copied,
            }
            if warm_cfg is not None
            else None,
            "rollouts": args.rollouts,
            "rollout_seed": rollout_seed,
            "n_act": args.n_act,
            "seed": args.seed,
            "train_seed": args.train_seed,
            "demo_noise": demo_noise,
            "dagger": {"rounds": args.dagger, "episodes": args.dagger_episodes}
            if args.dagger
            else None,
            "jobs": args.jobs,
            "machine": f"{os.cpu_count()} CPU cores, torch {torch.__version__}, "
            f"{args.jobs} job(s) at 1 torch thread, load average at start "
            f"{os.getloadavg()[0]:.1f}",
            **{k: recipe.get(k) for k in ("batch_size", "lr_policy", "lr_encoder")},
            "val_fraction": cfg0.val_fraction,
        },
        "timings": {},
        "closed_loop": {},
        "offline": {},
        "probe": {},
        "curves": {},
        "parameters": {},
    }
    if args.reuse:  # stages reused below keep the time they took when they ran
        res["timings"].update(
            {k: v for k, v in previous.get("timings", {}).items() if not k.startswith("total")}
        )
    lock = threading.Lock()

    def save() -> None:
        with lock:
            (out / "results.json").write_text(json.dumps(res, indent=2))
            write_readme(res, out / "README.md")

    def timed(key: str, seconds: float) -> None:
        with lock:
            res["timings"][key] = seconds

    t0 = time.perf_counter()

    def record(folder: Path, seed: int, n: int) -> None:
        if args.reuse and _count(folder) == n:
            return
        _log(f"recording {n} episodes (seed {seed}) into {folder}")
        shutil.rmtree(folder, ignore_errors=True)
        log = work / "logs" / f"record_{folder.name}.log"
        rec = ["record", "--out", folder, "--task", args.task, "--episodes", n, "--seed", seed]
        _mitas([*rec, *noise_args, *expert_args], log)

    jobs = [(f, s, n) for (f, s), n in zip(pieces, sizes, strict=True)]
    jobs.append((held, args.seed + 100_003, args.heldout))
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda j: record(*j), jobs))
    res["timings"]["record"] = time.perf_counter() - t0
    if args.reuse and "record" in previous.get("timings", {}):
        res["timings"]["record"] = previous["timings"]["record"]
    wins = total = 0
    from mitas_data.episode import EpisodeReader

    experts: set[tuple[str, str]] = set()
    for folder, _ in pieces:
        for f in sorted(folder.glob("*.mcap")):
            with EpisodeReader(f) as ep:
                wins, total = wins + bool(ep.success), total + 1
                extra = ep.info.extra
                if args.task == "key_insertion":  # the only task whose expert has a style
                    experts.add((extra.get("expert_style", "?"), extra.get("expert_push_mm", "?")))
    res["expert_success"] = [wins, total]
    res["params"]["experts"] = sorted(experts)  # (style, push mm) of the demos' expert
    save()

    trained = {v: threading.Event() for v in variants}  # set once a variant's run is trained

    def fit_and_measure(
        row: str,
        run: Path,
        data: list[Path],
        sensors: str,
        cotrain: bool,
        dest_name: str | None,
        init_from: Path | None = None,
    ) -> None:
        """Train ``run`` on ``data`` (unless reused), measure it, and report it as ``row``;
        ``dest_name``: the folder under OUT its checkpoint is committed to (None: not kept);
        ``init_from``: the run it starts from (with the warm recipe), None: from scratch."""
        recipe, steps = (args.config, args.steps) if init_from is None else (args.warm_config, None)
        cfg = _expected_config(recipe, sensors, cotrain, steps, args.train_seed, init_from)
        logs = work / "logs"
        if args.reuse and _trained(run, cfg):
            _log(f"{row}: reusing the trained run {run}")  # its timing: kept from before
        else:
            _log(f"{row}: training {cfg.steps} steps" + (f" from {init_from}" if init_from else ""))
            train_args = ["train", *data, "--out", run, "--config", recipe]
            train_args += ["--sensors", sensors, "--seed", args.train_seed, "--threads", 1]
            train_args += ["--force"] + (["--cotrain"] if cotrain else [])
            if steps is not None:
                train_args += ["--steps", steps]
            if init_from is not None:
                train_args += ["--init-from", init_from]
            timed(f"train_{row}", _mitas(train_args, logs / f"train_{row}.log"))
        if row in trained:
            trained[row].set()
        from mitas_data.evaluation.runs import load_run

        with lock:
            res["curves"][row] = loss_curve(run)
            res["parameters"][row] = load_run(run).policy.count_parameters()["total"]
            plot_curves(dict(res["curves"]), out / "loss_curves.png")
        save()
        sim_dir = run / "eval_sim"
        weights = _weights_id(run)
        stamp = {
            "weights": weights,
            "episodes": args.rollouts,
            "seed": rollout_seed,
            "n_act": args.n_act,
            "task": args.task,
            "steps": cfg.steps,
        }
        summary = sim_dir / "eval_sim.json"
        if not (args.reuse and _stamped(summary, stamp)):
            _log(f"{row}: {args.rollouts} closed-loop rollouts")
            ev = ["eval", run, "--sim", "--task", args.task, "--episodes", args.rollouts]
            ev += ["--seed", rollout_seed, "--n-act", args.n_act, "--threads", 1]
            ev += ["--out", sim_dir, "--overwrite"]
            timed(f"rollouts_{row}", _mitas(ev, logs / f"eval_sim_{row}.log"))
            _stamp(summary, stamp)
        js = json.loads(summary.read_text())
        js["run"] = f"{out.name}/{dest_name or row}"  # no local paths in what is committed
        rollouts = js.pop("rollouts", [])
        js.update(rollout_summary(rollouts))
        with lock:
            res["closed_loop"][row] = js
        _log(f"{row}: {js['successes']}/{js['episodes']} successes")
        save()
        offline = run / "eval_offline.json"
        stamp = {"weights": weights, "heldout": args.heldout, "steps": cfg.steps}
        if not (args.reuse and _stamped(offline, stamp)):
            ev = ["eval", run, "--data", held, "--seed", args.seed, "--threads", 1]
            timed(f"offline_{row}", _mitas([*ev, "--out", offline], logs / f"offline_{row}.log"))
            _stamp(offline, stamp)
        probe = run / "probe.json"
        if not (args.reuse and _stamped(probe, stamp)):
            pr = ["probe", run, "--data", held, "--out", probe]
            timed(f"probe_{row}", _mitas(pr, logs / f"probe_{row}.log"))
            _stamp(probe, stamp)
        off = json.loads(offline.read_text())
        with lock:
            res["offline"][row] = {k: off[k] for k in ("mse_normalised", "mse_physical")}
            rep = json.loads(probe.read_text())
            res["probe"][row] = {
                k: rep[k] for k in ("episodes", "windows", "folds", "targets", "scores")
            }
            res["notes"] = reading(res)
        if dest_name is not None:
            dest = out / dest_name
            shutil.rmtree(dest, ignore_errors=True)
            copy_for_inference(run, dest, extra=("metrics.jsonl",))
            # no local paths in what is committed
            local = [{**r, "path": Path(str(r.get("path", ""))).name} for r in rollouts]
            sim_js = {**js, "rollouts": local}
            (dest / "eval_sim.json").write_text(json.dumps(sim_js, indent=2))
            (dest / "eval_offline.json").write_text(json.dumps(res["offline"][row], indent=2))
            (dest / "probe.json").write_text(json.dumps(res["probe"][row], indent=2))
        save()

    def dagger_rollouts(name: str, policy: Path, r: int) -> list[Path]:
        """Round ``r``'s expert-labelled rollouts of ``policy``: half of them with the policy
        alone, half with the expert executing each step with probability 0.5."""
        folders = []
        for k, mix in enumerate(DAGGER_MIXES):
            n = args.dagger_episodes // len(DAGGER_MIXES)
            seed = args.seed + DAGGER_SEED + 20_000 * (r - 1) + 10_000 * k
            folder = work / "episodes" / "dagger" / name / f"round{r}_mix{mix:g}"
            folders.append(folder)
            # reused only when recorded by this very policy (a retrained one invalidates them)
            stamp = {"weights": _weights_id(policy), "episodes": n, "seed": seed}
            mark = folder.with_name(folder.name + ".rollouts")  # beside it: not an episode
            if args.reuse and _count(folder) == n and _stamped(mark, stamp):
                continue
            _log(f"{name}: DAgger round {r}, {n} rollouts at expert mix {mix:g}")
            shutil.rmtree(folder, ignore_errors=True)
            rec = ["record", "--policy", policy, "--out", folder, "--task", args.task]
            rec += ["--episodes", n, "--seed", seed, "--expert-mix", mix, "--threads", 1]
            log = work / "logs" / f"dagger_{name}_r{r}_{k}.log"
            timed(f"dagger_{name}_r{r}_{k}", _mitas(rec, log))
            mark.write_text(f"{n} rollouts of {policy}\n")
            _stamp(mark, stamp)
        return folders

    def variant(name: str) -> None:
        sensors, cotrain = VARIANTS[name]
        data = [f for f, _ in pieces]
        run = work / "runs" / name
        source = None
        if name in warm:
            trained[args.warm_from].wait()
            source = work / "runs" / args.warm_from
            if not _trained(
                source,
                _expected_config(
                    args.config, *VARIANTS[args.warm_from], args.steps, args.train_seed
                ),
            ):
                raise SystemExit(f"{name}: the warm start's source {source} did not train")
        try:
            fit_and_measure(name, run, data, sensors, cotrain, name, source)
        finally:  # a failed run releases the variants that wait for it (they then stop)
            trained[name].set()
        for r in range(1, args.dagger + 1):
            data = data + dagger_rollouts(name, run, r)
            run = work / "runs" / f"{name}-dagger{r}"
            row = f"{name}+DAgger" + (f"{r}" if args.dagger > 1 else "")
            fit_and_measure(row, run, data, sensors, cotrain, f"{name}-dagger{r}")

    # the longest first; with a warm start, its source first and the warm-started ones last
    order = sorted(
        variants, key=lambda v: (v in warm, v != args.warm_from if warm else False, -COST[v])
    )
    with ThreadPoolExecutor(args.jobs) as pool:
        for f in [pool.submit(variant, v) for v in order]:
            f.result()
    # table rows in the paper's order, whatever order they finished in
    rows = list(variants)  # then the DAgger rows, round by round
    for r in range(1, args.dagger + 1):
        rows += [f"{v}+DAgger" + (f"{r}" if args.dagger > 1 else "") for v in variants]
    for key in ("closed_loop", "offline", "probe", "curves"):
        res[key] = {v: res[key][v] for v in rows if v in res[key]}
    res["notes"] = reading(res)
    res["status"] = "complete"
    for v, c in res["curves"].items():  # a stage reused without a timing: its time in steps
        if math.isnan(res["timings"].get(f"train_{v}", math.nan)):
            res["timings"][f"train_{v}"] = c["train_s"][0]
    stages = [v for k, v in res["timings"].items() if k not in ("total", "total_estimated")]
    if args.reuse:  # no wall clock: the stages' command time shared by the jobs
        res["timings"].pop("total", None)
        res["timings"]["total_estimated"] = float(
            res["timings"].get("record", 0.0)
            + (np.nansum(stages) - res["timings"].get("record", 0.0)) / args.jobs
        )
    else:
        res["timings"]["total"] = time.perf_counter() - t0
    save()
    took = res["timings"].get("total", res["timings"].get("total_estimated", 0.0))
    _log(f"done: {took / 60:.0f} min; results in {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
