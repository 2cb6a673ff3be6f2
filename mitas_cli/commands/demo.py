"""``mitas demo``: the main job on the simulated rig, end to end."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import TaskID
from rich.table import Table

from mitas_data.pipeline import run_demo

from .._console import console, err_console, progress_bar


def demo(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Folder for everything the demo makes.")
    ] = Path("runs/demo"),
    task: Annotated[
        list[str] | None, typer.Option(help="Sim task(s); default: every task.", show_default=False)
    ] = None,
    episodes: Annotated[int, typer.Option(min=1, help="Episodes per task.")] = 3,
    seed: Annotated[int, typer.Option(help="Seed; the same seed gives the same files.")] = 0,
) -> None:
    """Record sim episodes for each task, validate them and print their summary."""
    with progress_bar() as bar:
        jobs: dict[str, TaskID] = {}

        def progress(step: str, done: int, total: int) -> None:
            if step not in jobs:
                jobs[step] = bar.add_task(step, total=total)
            bar.update(jobs[step], completed=done)

        result = run_demo(out, tasks=task, episodes=episodes, seed=seed, progress=progress)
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


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
