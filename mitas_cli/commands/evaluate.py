"""``mitas eval RUN``: offline metrics (``--data``) or closed-loop sim success (``--sim``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from mitas_data.errors import UsageError

from .._console import console, progress_bar


def evaluate(
    run: Annotated[
        Path, typer.Argument(help="Run folder (or checkpoint folder).", show_default=False)
    ],
    data: Annotated[
        list[Path] | None, typer.Option("--data", help="Held-out episodes for offline metrics.")
    ] = None,
    sim: Annotated[
        bool, typer.Option("--sim", help="Closed-loop rollouts in the simulated rig.")
    ] = False,
    task: Annotated[str, typer.Option(help="Sim task for --sim.")] = "key_insertion",
    episodes: Annotated[int, typer.Option(min=1, help="Rollouts for --sim.")] = 10,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Where results go.")] = None,
    n_act: Annotated[int, typer.Option(help="Actions executed per plan (--sim).")] = 2,
    flow_steps: Annotated[int, typer.Option(help="Euler steps K per plan.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of noise and rollout resets.")] = 0,
    threads: Annotated[
        int | None,
        typer.Option(min=1, help="Torch CPU threads; 1 is often fastest for batch-1 rollouts."),
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace existing rollout files.")] = False,
) -> None:
    """Evaluate a trained policy: action MSE per dimension (--data) or success rate (--sim)."""
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    if sim == bool(data):
        raise UsageError("give exactly one of --data PATH... and --sim")
    if data:
        from mitas_data.evaluate import DIMS, evaluate_offline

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
    from mitas_data.rollout import evaluate_sim

    target_dir = out or run / f"eval_sim_{task}"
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
            progress=lambda done, total, r: bar.update(job, completed=done),
        )
    lo, hi = res.ci95
    console.print(
        f"success {res.successes}/{res.episodes} = {res.success_rate:.0%} "
        f"(95 % interval {lo:.0%}–{hi:.0%}) on {task}",
        highlight=False,
    )
    console.print(f"rollouts and eval_sim.json: {target_dir}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("eval")(evaluate)
