"""``mitas eval RUN``: offline metrics (``--data``), closed-loop sim success (``--sim``) or
closed-loop rollouts on a rig (``--rig FILE.toml``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from mitas_data.errors import UsageError

from .._console import console, progress_bar


def evaluate(
    run: Annotated[
        Path,
        typer.Argument(
            help="Run folder, checkpoint folder, or a policy exported by `mitas export onnx` "
            "(.onnx, for --sim and --rig).",
            show_default=False,
        ),
    ],
    data: Annotated[
        list[Path] | None, typer.Option("--data", help="Held-out episodes for offline metrics.")
    ] = None,
    sim: Annotated[
        bool, typer.Option("--sim", help="Closed-loop rollouts in the simulated rig.")
    ] = False,
    rig: Annotated[
        Path | None,
        typer.Option("--rig", help="Closed-loop rollouts on the rig of this config (TOML)."),
    ] = None,
    duration: Annotated[
        float | None, typer.Option(help="Seconds per rollout on a rig (--rig).")
    ] = None,
    task: Annotated[str, typer.Option(help="Sim task for --sim.")] = "key_insertion",
    episodes: Annotated[int, typer.Option(min=1, help="Rollouts for --sim.")] = 10,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Where results go.")] = None,
    n_act: Annotated[int, typer.Option(help="Actions executed per plan (--sim).")] = 2,
    flow_steps: Annotated[int, typer.Option(help="Euler steps K per plan.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of noise and rollout resets.")] = 0,
    threads: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="CPU threads (torch, or the runtime of an .onnx policy); 1 is often fastest "
            "for batch-1 rollouts.",
        ),
    ] = None,
    runtime: Annotated[
        str | None,
        typer.Option(
            help="Runtime of an exported .onnx policy: onnxruntime (default, float32), "
            "openvino, or openvino-bf16 (bfloat16 compute where the CPU has it; docs/deploy.md).",
            show_default=False,
        ),
    ] = None,
    noise_scale: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="Multiply the flow's start noise x0 of every plan by this (--sim, --rig): 1 "
            "samples as trained; 0 integrates from x0 = 0, so the policy repeats itself where "
            "its observation does (no retries at random).",
        ),
    ] = 1.0,
    overwrite: Annotated[bool, typer.Option(help="Replace existing rollout files.")] = False,
) -> None:
    """Evaluate a trained policy: action MSE per dimension (--data), success rate (--sim), or
    closed-loop rollouts on a rig, each recorded as an episode (--rig FILE.toml)."""
    from mitas_data.evaluation.planners import is_exported

    exported = is_exported(run)
    if runtime is not None and not exported:
        raise UsageError("--runtime applies to an exported policy (.onnx)", path=run)
    if exported and data:
        raise UsageError(
            "offline metrics (--data) need the run folder; an exported policy runs --sim and --rig",
            path=run,
        )
    if data and noise_scale != 1.0:
        raise UsageError("--noise-scale applies to closed-loop rollouts (--sim, --rig)")
    if rig is not None:
        if sim or data:
            raise UsageError("give exactly one of --data PATH..., --sim and --rig FILE.toml")
        _eval_rig(
            run,
            rig,
            episodes,
            out,
            duration,
            n_act,
            flow_steps,
            seed,
            threads,
            runtime,
            overwrite,
            noise_scale,
        )
        return
    if sim == bool(data):
        raise UsageError("give exactly one of --data PATH..., --sim and --rig FILE.toml")
    if data:
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
        from mitas_data.evaluation.offline import DIMS, evaluate_offline

        target = out or run / "eval_offline.json"
        with progress_bar() as bar:
            job = bar.add_task("offline eval", total=None)
            m = evaluate_offline(
                run,
                data,
                steps=flow_steps,
                seed=seed,
                out=target,
                progress=lambda done, total: bar.update(job, completed=done, total=total),
            )
        table = Table(
            title=f"action MSE over {m.windows} windows of {m.episodes} episodes", box=None
        )
        table.add_column("scope")
        for d in DIMS:
            table.add_column(f"{d} norm")
        for d, unit in zip(DIMS, ("mm²", "mm²", "mm²", "deg²"), strict=True):
            table.add_column(f"{d} {unit}")
        rows = [("all", m.normalised, m.physical)] + [
            (t, v["mse_normalised"], v["mse_physical"]) for t, v in m.per_task.items()
        ]
        for name, norm, phys in rows:
            scale = {"dx": 1e6, "dy": 1e6, "dz": 1e6, "dyaw": (180 / 3.141592653589793) ** 2}
            table.add_row(
                name,
                *(f"{norm[d]:.4f}" for d in DIMS),
                *(f"{phys[d] * scale[d]:.3f}" for d in DIMS),
            )
        console.print(table)
        console.print(f"metrics: {target}", highlight=False)
        return
    from mitas_data.evaluation.closed_loop import evaluate_sim

    target_dir = out or _results_dir(run, f"eval_sim_{task}")
    with progress_bar() as bar:
        job = bar.add_task(f"rollouts {task}", total=episodes)
        res = evaluate_sim(
            run,
            task=task,
            episodes=episodes,
            out=target_dir,
            seed=seed,
            n_act=n_act,
            flow_steps=flow_steps,
            overwrite=overwrite,
            threads=threads,
            runtime=runtime,
            noise_scale=noise_scale,
            progress=lambda done, total, r: bar.update(job, completed=done),
        )
    lo, hi = res.ci95
    scaled = "" if noise_scale == 1.0 else f" (start noise x{noise_scale:g})"
    console.print(
        f"success {res.successes}/{res.episodes} = {res.success_rate:.0%} "
        f"(95 % interval {lo:.0%}–{hi:.0%}) on {task}{scaled}",
        highlight=False,
    )
    console.print(f"rollouts and eval_sim.json: {target_dir}", highlight=False)


def _eval_rig(
    run: Path,
    rig: Path,
    episodes: int,
    out: Path | None,
    duration: float | None,
    n_act: int,
    flow_steps: int,
    seed: int,
    threads: int | None,
    runtime: str | None,
    overwrite: bool,
    noise_scale: float,
) -> None:
    import contextlib
    import sys

    from mitas_data.evaluation.rig import evaluate_rig
    from mitas_data.rig import load_rig_config
    from mitas_data.rig.teleop import KeyInput

    from .record import render_episode

    config = load_rig_config(rig)
    target = out or _results_dir(run, f"eval_rig_{config.name}")
    with contextlib.ExitStack() as stack:
        keys = stack.enter_context(KeyInput(sys.stdin.fileno())) if sys.stdin.isatty() else None
        res = evaluate_rig(
            run,
            config,
            episodes=episodes,
            out=target,
            duration_s=duration,
            keys=keys,
            n_act=n_act,
            flow_steps=flow_steps,
            seed=seed,
            threads=threads or 1,
            runtime=runtime,
            overwrite=overwrite,
            noise_scale=noise_scale,
            on_episode=render_episode,
            status=lambda msg: console.print(f"[dim]{msg}[/]", highlight=False),
        )
    console.print(
        f"success {res.successes}/{len(res.episodes)} ({res.known} outcome(s) known) on rig "
        f"{config.name}; rollouts and eval_rig.json: {target}",
        highlight=False,
    )


def _results_dir(run: Path, name: str) -> Path:
    """Default results folder: inside a run folder; beside an exported policy, named after it."""
    from mitas_data.evaluation.planners import is_exported

    return run.with_name(f"{run.stem}_{name}") if is_exported(run) else run / name


def register(app: typer.Typer) -> None:
    app.command("eval")(evaluate)
