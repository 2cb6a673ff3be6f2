"""``mitas demo``: the main job on the simulated rig, end to end."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import TaskID
from rich.table import Table

from mitas_cli.pipeline import run_demo

from .._console import console, err_console, progress_bar


def demo(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Folder for everything the demo makes.")
    ] = Path("runs/demo"),
    task: Annotated[
        list[str] | None, typer.Option(help="Sim task(s); default: every task.", show_default=False)
    ] = None,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per task.")] = 6,
    seed: Annotated[int, typer.Option(help="Seed; the same seed gives the same files.")] = 0,
    train_steps: Annotated[int, typer.Option(min=0, help="Training steps (0: record only).")] = 400,
    config: Annotated[
        Path | None,
        typer.Option(help="Training options (TOML); default: those of examples/train_tiny.toml."),
    ] = None,
    rollouts: Annotated[int, typer.Option(min=0, help="Closed-loop rollouts per task.")] = 5,
    overwrite: Annotated[
        bool, typer.Option(help="Replace what an earlier demo wrote into --out.")
    ] = False,
) -> None:
    """Run the main job on the simulated rig, end to end.

    Record sim episodes for each task, validate and summarise them, train a tiny policy, and
    evaluate it offline on held-out episodes and closed loop in the simulated rig.
    """
    from mitas_cli.pipeline import DEMO_TRAIN_OPTIONS
    from mitas_data.training.config import TrainConfig

    options = TrainConfig.from_toml(config).to_dict() if config else dict(DEMO_TRAIN_OPTIONS)
    options.pop("steps", None)
    with progress_bar() as bar:
        jobs: dict[str, TaskID] = {}

        def progress(step: str, done: int, total: int) -> None:
            if step not in jobs:
                jobs[step] = bar.add_task(step, total=total)
            bar.update(jobs[step], completed=done)

        result = run_demo(
            out,
            tasks=task,
            episodes=episodes,
            seed=seed,
            train_steps=train_steps,
            train_options=options,
            rollouts=rollouts,
            overwrite=overwrite,
            progress=progress,
        )
    table = Table(title="episodes", box=None)
    for col in ("file", "task", "duration s", "MB", "success", "valid"):
        table.add_column(col)
    for s in result.summaries:
        ok = not result.problems.get(s.path)
        table.add_row(
            str(s.path.relative_to(result.out)),
            s.task,
            f"{s.duration_s:.1f}",
            f"{s.size_bytes / 1e6:.1f}",
            {True: "yes", False: "no", None: "?"}[s.success],
            "[green]yes[/]" if ok else "[red]no[/]",
        )
    console.print(table)
    for problems in result.problems.values():
        for p in problems:
            err_console.print(p.render(), highlight=False)
    for name, (wins, n) in result.expert_success.items():
        console.print(f"expert success on {name}: {wins}/{n}")
    console.print(f"episodes written to {result.out / 'episodes'}")
    if not result.valid:
        raise typer.Exit(code=1)
    if result.train is not None:
        t = result.train
        console.print(
            f"trained {t.parameters['total']:,} parameters for {t.steps} steps: loss "
            f"{t.final_loss:.4f}; run in {result.run}",
            highlight=False,
        )
    if result.offline is not None:
        norm = result.offline.normalised
        console.print(
            f"offline action MSE (normalised) on {result.offline.episodes} held-out episodes: "
            + ", ".join(f"{k} {v:.3f}" for k, v in norm.items())
            + f"; {result.offline_path}",
            highlight=False,
        )
    for name, ev in result.closed_loop.items():
        lo, hi = ev.ci95
        console.print(
            f"closed loop on {name}: {ev.successes}/{ev.episodes} = {ev.success_rate:.0%} "
            f"(95 % interval {lo:.0%}–{hi:.0%}); rollouts in {ev.rollouts[0].path.parent}",
            highlight=False,
        )
    if result.recording is not None:
        console.print(f"Rerun recording: {result.recording} (open with `rerun {result.recording}`)")
    if result.attention is not None:
        console.print(f"attention report: {result.attention.html} (+ .png, .csv, .rrd)")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
