"""``mitas validate PATH...``: exit 0 only if every file is a valid mitas episode."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mitas_data.episode.validate import ValidationOptions, episode_files, validate_episode

from .._console import console, err_console


def validate(
    paths: Annotated[
        list[Path], typer.Argument(help="Episode files or folders.", show_default=False)
    ],
    rate_tolerance: Annotated[float, typer.Option(help="Allowed relative rate deviation.")] = 0.2,
    gap_periods: Annotated[float, typer.Option(help="Gap limit in declared periods.")] = 5.0,
    min_gap: Annotated[float, typer.Option(help="Gaps shorter than this (s) are fine.")] = 0.1,
    quick: Annotated[
        bool,
        typer.Option(
            help="Check the summary, indexes and attachments only; skip reading every message."
        ),
    ] = False,
) -> None:
    """Check episodes; print each problem on its own line naming file, stream and time."""
    files = episode_files(paths, required=True)
    opts = ValidationOptions(
        rate_tolerance=rate_tolerance, gap_periods=gap_periods, min_gap_s=min_gap, decode=not quick
    )
    bad = 0
    for path in files:
        problems = validate_episode(path, options=opts)
        for problem in problems:
            err_console.print(problem.render(), highlight=False, soft_wrap=True)
        if problems:
            bad += 1
        else:
            console.print(f"[green]ok[/] {path}", highlight=False)
    console.print(f"{len(files) - bad} of {len(files)} file(s) valid", highlight=False)
    if bad:
        raise typer.Exit(code=1)


def register(app: typer.Typer) -> None:
    app.command("validate")(validate)
