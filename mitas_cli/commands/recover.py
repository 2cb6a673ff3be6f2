"""``mitas recover BROKEN -o FIXED``: salvage a truncated or killed recording."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mitas_data.episode.recover import recover_episode

from .._console import console, err_console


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
    keep_source: Annotated[
        bool, typer.Option(help="Leave an unfinished source in place (default: rename it .bak).")
    ] = False,
) -> None:
    """Copy every complete chunk into a valid, indexed episode file.

    Each stream keeps every message of its own complete chunks; streams are trimmed to a common
    end only where validity requires it (a recording cut in its first seconds), each by at most
    one chunk. The copy is validated (every check but rates and gaps, the recording's own) before
    it is moved into place: if what is left is not a valid episode, nothing is written, the
    source is untouched and the exit code is 1. After a
    successful recovery an unfinished source (a .partial, or a file cut before its footer) gets
    .bak appended in its folder (ep.mcap.partial -> ep.mcap.partial.bak, or .1.bak, .2.bak ...
    when taken), so `mitas validate FOLDER` passes; nothing is deleted.
    """
    report = recover_episode(broken, output, overwrite=overwrite, keep_source=keep_source)
    if report.complete:
        console.print(f"{report.source} was complete; copied to {report.output}", highlight=False)
    else:
        console.print(
            f"recovered {report.output}: kept {sum(report.kept.values())} messages over "
            f"{report.duration_s:.3f} s, lost the last {report.bytes_lost} bytes "
            f"({report.stop_reason})",
            highlight=False,
            soft_wrap=True,
        )
    for stream, n in sorted(report.kept.items()):
        last = (report.last_ns[stream] - report.first_ns) / 1e9
        cut = report.trimmed.get(stream, 0)
        note = f" ({cut} left out so that the streams overlap as validity requires)" if cut else ""
        console.print(
            f"  {stream:<14} {n:>7} messages, last at {last:.3f} s{note}", highlight=False
        )
    if report.moved_to is not None:
        console.print(
            f"moved the source aside to {report.moved_to}", highlight=False, soft_wrap=True
        )
    elif report.move_error:
        err_console.print(
            f"warning: {report.source} stays in place ({report.move_error}); move it out of the "
            "folder before `mitas validate`",
            highlight=False,
            soft_wrap=True,
        )


def register(app: typer.Typer) -> None:
    app.command("recover")(recover)
