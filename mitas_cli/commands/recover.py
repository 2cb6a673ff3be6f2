"""``mitas recover BROKEN -o FIXED``: salvage a truncated or killed recording."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mitas_data.episode.recover import recover_episode

from .._console import console


def recover(
    broken: Annotated[
        Path, typer.Argument(help="The truncated or unfinished file.", show_default=False)
    ],
    output: Annotated[
        Path | None,
        typer.Option(
            "-o", "--output", help="Where to write (default: drop .partial, or add .recovered)."
        ),
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing output file.")] = False,
) -> None:
    """Copy every complete chunk into a valid, indexed episode file."""
    report = recover_episode(broken, output, overwrite=overwrite)
    if report.complete:
        console.print(f"{report.source} was complete; copied to {report.output}", highlight=False)
    else:
        console.print(
            f"recovered {report.output}: kept {sum(report.kept.values())} messages over "
            f"{report.duration_s:.3f} s, lost the last {report.bytes_lost} bytes "
            f"({report.stop_reason})",
            highlight=False,
        )
    for stream, n in sorted(report.kept.items()):
        last = (report.last_ns[stream] - report.first_ns) / 1e9
        cut = report.trimmed.get(stream, 0)
        note = f" ({cut} after the other streams' end left out)" if cut else ""
        console.print(
            f"  {stream:<14} {n:>7} messages, last at {last:.3f} s{note}", highlight=False
        )


def register(app: typer.Typer) -> None:
    app.command("recover")(recover)
