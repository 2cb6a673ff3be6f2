"""``mitas record --rig sim``: record episodes from a rig (the simulated rig for now)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mitas_data.errors import UsageError

from .._console import console, progress_bar


def _task_list() -> str:
    from mitas_data.sim import TASKS

    return "; ".join(f"{name}: {task.description}" for name, task in TASKS.items())


def record(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the episode files.")],
    rig: Annotated[
        str, typer.Option(help="'sim' (the simulated rig) or a rig config file.")
    ] = "sim",
    task: Annotated[
        str | None, typer.Option(help="Sim task (default key_insertion); see the list above.")
    ] = None,
    episodes: Annotated[int, typer.Option(min=1, help="How many episodes to record.")] = 1,
    seed: Annotated[
        int, typer.Option(help="Seed of the first episode; the same seed gives the same files.")
    ] = 0,
    overwrite: Annotated[bool, typer.Option(help="Replace existing episode files.")] = False,
) -> None:
    """Record episodes from a rig (default: the simulated rig).

    With --rig sim, a scripted expert with privileged state acts in the simulated rig and every
    sensor stream is rendered at its own rate.
    """
    if rig != "sim":
        raise UsageError(
            f"rig {rig!r}: only the simulated rig ('--rig sim') is available in this version"
        )
    from mitas_data.sim import record_sim

    with progress_bar() as bar:
        job = bar.add_task(f"recording {task or 'key_insertion'}", total=episodes)
        results = record_sim(
            out,
            task=task or "key_insertion",
            episodes=episodes,
            seed=seed,
            overwrite=overwrite,
            progress=lambda *_: bar.advance(job),
        )
    ok = sum(1 for r in results if r.success)
    for r in results:
        mark = "[green]success[/]" if r.success else "[red]failure[/]"
        console.print(f"  {r.path}  {r.duration_s:.1f} s  {mark}", highlight=False)
    console.print(
        f"recorded {len(results)} episode(s) in {out}; expert success {ok}/{len(results)}"
    )


def register(app: typer.Typer) -> None:
    cmd = app.command("record", epilog="Sim tasks: " + _safe_task_list())
    cmd(record)


def _safe_task_list() -> str:
    try:
        return _task_list()
    except ImportError:  # the sim is optional at import time of the CLI
        return "key_insertion"
