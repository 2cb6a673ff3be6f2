"""``mitas export lerobot EPISODES... -o OUT``: mitas episodes → one LeRobot v3.0 dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mitas_data.episode.validate import episode_files
from mitas_data.export import export_lerobot

from .._console import console, progress_bar

export_app = typer.Typer(
    name="export",
    help="Write mitas episodes in other dataset formats.",
    no_args_is_help=True,
)


@export_app.command("lerobot")
def lerobot(
    episodes: Annotated[
        list[Path], typer.Argument(help="Episode files or folders of them.", show_default=False)
    ],
    out: Annotated[Path, typer.Option("-o", "--out", help="Dataset folder to create.")],
    fps: Annotated[int, typer.Option(help="Frames per second of the dataset (resampled).")] = 15,
    streams: Annotated[
        str | None,
        typer.Option(help="Videos, comma separated: wrist,gelsight,evetac (default: all present)."),
    ] = None,
    robot_type: Annotated[str | None, typer.Option(help="robot_type in info.json.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing dataset.")] = False,
) -> None:
    """Export episodes as a LeRobot v3.0 dataset (parquet, mp4, meta/info.json, stats); raw
    events and native rates do not go (see docs/export.md)."""
    files = episode_files(episodes, required=True)
    chosen = [s.strip() for s in streams.split(",") if s.strip()] if streams is not None else None
    with progress_bar() as progress:
        task = progress.add_task("episodes", total=len(files))
        result = export_lerobot(
            files,
            out,
            fps=fps,
            streams=chosen,
            overwrite=overwrite,
            robot_type=robot_type,
            on_episode=lambda done, total: progress.update(task, completed=done, total=total),
        )
    console.print(
        f"[green]ok[/] {result.root}: {result.episodes} episode(s), {result.frames} frames at "
        f"{fps} fps, videos {', '.join(result.streams) or 'none'} ({result.seconds:.2f} s)",
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    app.add_typer(export_app, name="export")
