"""``mitas probe RUN --data EPISODES``: how well a policy's features determine the sim's
privileged in-hand pose, per sensor and level (input, stem, tokens), on held-out episodes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from .._console import console, progress_bar

if TYPE_CHECKING:
    from mitas_data.functional.probe import ProbeScore


def probe(
    run: Annotated[
        Path, typer.Argument(help="Run folder (or checkpoint folder).", show_default=False)
    ],
    data: Annotated[
        list[Path],
        typer.Option(
            "--data",
            help="Held-out episodes recorded in the simulated rig (files or folders).",
            show_default=False,
        ),
    ],
    windows: Annotated[
        int,
        typer.Option(
            min=1,
            help="Windows per episode, evenly spaced from the first to the last; 1 probes each "
            "episode's first window only (the reset, before the arm has moved: on expert demos "
            "later windows show the expert's correction for the grasp to the wrist camera).",
        ),
    ] = 8,
    folds: Annotated[int, typer.Option(min=2, help="Episode-wise cross-validation folds.")] = 5,
    alpha: Annotated[
        float, typer.Option(min=0.0, help="Ridge penalty, per training window.")
    ] = 1.0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="JSON report (default RUN/probe.json).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Probe a policy: ridge regression of each episode's in-hand pose (key_insertion: u, v mm,
    yaw deg; wiping: u mm, tilt deg; from the sim's outcome record) and of the contact force
    at each window (N; episodes that record the sim's contact trace) from every sensor's
    normalised input, stem tokens and fused conditioning tokens, cross-validated over episodes.
    A sensor whose input scores high and whose tokens score low is one the encoder has not
    learnt to read."""
    from mitas_data.evaluation.probe import probe_run

    target = out or run / "probe.json"
    with progress_bar() as bar:
        job = bar.add_task("probe", total=None)
        report = probe_run(
            run,
            data,
            windows_per_episode=windows,
            folds=folds,
            alpha=alpha,
            out=target,
            progress=lambda done, total: bar.update(job, completed=done, total=total),
        )
    if as_json:
        console.print_json(json.dumps(report.to_json()))
        return
    table = Table(
        title=f"held-out R² (rms) over {report.windows} windows of {report.episodes} episodes, "
        f"{report.folds} folds",
        box=None,
    )
    table.add_column("sensor")
    table.add_column("level")
    for t, unit in report.targets.items():
        table.add_column(f"{t.removeprefix('in_hand_')} ({unit})", justify="right")
    for sensor, levels in report.scores.items():
        for level, by_t in levels.items():
            table.add_row(sensor, level, *(_cell(v) for v in by_t.values()))
    console.print(table)
    console.print(f"saved {target}", highlight=False)


def _cell(score: ProbeScore) -> str:
    """R² (rms), or a dash where the target does not vary over the probed windows (the contact
    force at the reset, with --windows 1): R² is undefined there."""
    return "— (constant)" if score.std == 0 else f"{score.r2:+.2f} ({score.rms:.2f})"


def register(app: typer.Typer) -> None:
    app.command("probe")(probe)
