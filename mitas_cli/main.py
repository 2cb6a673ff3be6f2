"""The ``mitas`` command line: the root only wires commands; errors become messages here, once.

Set ``MITAS_DEBUG=1`` to see the full traceback of an error.
"""

from __future__ import annotations

import errno
import os
import sys
import warnings
from typing import Annotated, Any

import typer
from rich.markup import escape

from mitas_data import __version__
from mitas_data.errors import InterruptedByUserError, MitasError

from . import _console, _help
from ._console import console, err_console
from .commands import (
    attention_report,
    convert,
    demo,
    evaluate,
    export,
    info,
    probe,
    record,
    recover,
    train,
    validate,
    viz,
    windows,
)

_help.install()
app = typer.Typer(
    name="mitas",
    help="Data toolkit and episode format for multi-resolution tactile imitation learning.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="markdown",  # docstring paragraphs reflow to the terminal width
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _print_version(value: bool) -> None:
    if value:
        console.print(f"mitas {__version__}", highlight=False)
        raise typer.Exit()


@app.callback()
def _root(
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No progress output (results still print).")
    ] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Data toolkit and episode format for multi-resolution tactile imitation learning."""
    _console.QUIET = quiet


for module in (
    demo,
    record,
    convert,
    export,
    info,
    validate,
    recover,
    windows,
    train,
    evaluate,
    probe,
    viz,
    attention_report,
):
    module.register(app)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    err_console.print(f"[yellow]warning:[/] {escape(str(message))}", highlight=False)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``mitas`` console script; returns the exit code."""
    debug = os.environ.get("MITAS_DEBUG", "") not in ("", "0")
    try:
        with warnings.catch_warnings():
            if not debug:  # one plain line per warning, not Python's file:line form
                warnings.showwarning = _show_warning
            app(args=argv, prog_name="mitas")
    except SystemExit as exit_:
        code = exit_.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except MitasError as err:
        interrupted = isinstance(err, InterruptedByUserError)  # Ctrl-C: says what was kept
        if debug and not interrupted:
            raise
        label = "[yellow]interrupted:[/]" if interrupted else "[bold red]error:[/]"
        # messages are plain text: escape them, or "mitas[franka]" would read as rich markup
        err_console.print(f"{label} {escape(err.render())}", highlight=False)
        if err.hint:
            err_console.print(f"[dim]hint:[/] {escape(err.hint)}", highlight=False)
        return err.exit_code
    except KeyboardInterrupt:
        err_console.print("[yellow]interrupted[/]")
        return 130
    except BrokenPipeError:
        raise  # `mitas info | head`: the reader left; not a failure of the command
    except OSError as err:  # the machine, not the data: a full disk, a permission, a lost mount
        if debug:
            raise
        where = f"{err.filename}: " if err.filename else ""
        err_console.print(
            f"[bold red]error:[/] {escape(where + (err.strerror or str(err)))}", highlight=False
        )
        if err.errno in (errno.ENOSPC, errno.EDQUOT):
            err_console.print(f"[dim]hint:[/] {escape(_disk_full_hint())}", highlight=False)
        return 1
    return 0


def _disk_full_hint() -> str:
    from mitas_data.data.cache import default_cache_dir

    return (
        f"free disk space; the window cache ({default_cache_dir()}) may be deleted (it is "
        "rebuilt on demand) or moved to a larger disk with MITAS_CACHE_DIR, and it keeps at "
        "most 50 GiB (WindowDataset's cache_max_bytes)"
    )


if __name__ == "__main__":
    sys.exit(main())
