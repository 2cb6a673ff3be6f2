"""``mitas info FILE...``: summarise episode files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from mitas_data.episode.summary import EpisodeSummary, summarize_episode
from mitas_data.episode.validate import episode_files

from .._console import console


def info(
    paths: Annotated[
        list[Path], typer.Argument(help="Episode files or folders.", show_default=False)
    ],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object per file (JSON lines).")
    ] = False,
) -> None:
    """Summarise episodes: streams with counts, rates and times, and the metadata."""
    for path in episode_files(paths, required=True):
        summary = summarize_episode(path)
        if as_json:
            print(json.dumps(summary.to_json()))
        else:
            render(summary)


def render(s: EpisodeSummary) -> None:
    success = {True: "[green]success[/]", False: "[red]failure[/]", None: "[yellow]unknown[/]"}
    console.print(
        f"[bold]{s.path}[/]  {s.size_bytes / 1e6:.2f} MB  format {s.format_version}  "
        f"task [cyan]{s.task}[/]  episode {s.episode_index}  {s.duration_s:.2f} s  "
        f"{success[s.success]}",
        highlight=False,
    )
    table = Table(box=None, pad_edge=False)
    for col in ("stream", "schema", "count", "rate Hz", "declared Hz", "first s", "last s"):
        table.add_column(col, justify="left" if col in ("stream", "schema") else "right")
    t0 = min((st.first_ns for st in s.streams if st.count), default=0)
    for st in s.streams:
        table.add_row(
            st.name,
            st.schema,
            str(st.count),
            f"{st.rate_hz:.2f}",
            f"{st.declared_rate_hz:g}",
            f"{(st.first_ns - t0) / 1e9:.3f}",
            f"{(st.last_ns - t0) / 1e9:.3f}",
        )
    console.print(table)
    episode = s.metadata.get("mitas.episode", {})
    console.print(
        "  " + "  ".join(f"[dim]{k}[/]={v}" for k, v in sorted(episode.items())), highlight=False
    )
    if s.attachments:
        console.print(f"  [dim]attachments[/] {', '.join(s.attachments)}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
