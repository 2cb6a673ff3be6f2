"""``mitas viz EPISODE.mcap [MORE...] [--save OUT.rrd]``: episodes in the Rerun viewer."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mitas_data.episode.validate import episode_files

from .._console import console, progress_bar


def viz(
    paths: Annotated[
        list[Path], typer.Argument(help="Episode files or folders.", show_default=False)
    ],
    save: Annotated[
        Path | None,
        typer.Option("--save", "-o", help="Write a .rrd recording instead of opening the viewer."),
    ] = None,
    events: Annotated[
        bool, typer.Option(help="Log the raw Evetac events (the largest entity).")
    ] = True,
    event_bin_ms: Annotated[
        float, typer.Option(min=0.1, help="Raw events shown per batch, ms.")
    ] = 5.0,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --save file.")] = False,
) -> None:
    """Show episodes on one timeline: wrist RGB, GelSight and its difference to the no-contact
    reference, Evetac frames, raw events and activation, end-effector path, actions, task and
    outcome, laid out by a default blueprint (one tab per episode)."""
    from mitas_data.viz import VizConfig, visualize

    files = episode_files(paths, required=True)
    cfg = VizConfig(events=events, event_bin_ns=round(event_bin_ms * 1e6))
    with progress_bar() as bar:
        job = bar.add_task("logging episodes", total=len(files))
        logged = visualize(
            files,
            save=save,
            config=cfg,
            overwrite=overwrite,
            progress=lambda _ep: bar.advance(job),
        )
    rows = sum(sum(ep.rows.values()) for ep in logged)
    where = f"saved {save}" if save is not None else "sent to the viewer"
    console.print(f"{len(logged)} episode(s), {rows} rows: {where}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("viz")(viz)
