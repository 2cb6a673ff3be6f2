"""``mitas attention-report RUN EPISODE.mcap --out DIR``: a policy's attention per modality."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .._console import console, progress_bar


def attention_report(
    run: Annotated[Path, typer.Argument(help="Training run folder (or a checkpoint folder).")],
    episode: Annotated[Path, typer.Argument(help="Episode file to replay the policy over.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the report files.")],
    flow_steps: Annotated[int, typer.Option(min=1, help="Euler steps per action chunk.")] = 10,
    capture: Annotated[
        str, typer.Option(help="Average attention over 'all' Euler steps or the 'last' one.")
    ] = "all",
    batch_size: Annotated[int, typer.Option(min=1, help="Control steps per forward pass.")] = 16,
    seed: Annotated[int, typer.Option(help="Seed of the flow noise.")] = 0,
    device: Annotated[str, typer.Option(help="Torch device (cpu, cuda).")] = "cpu",
    overwrite: Annotated[bool, typer.Option(help="Replace existing report files.")] = False,
) -> None:
    """Replay the policy over every control step of the episode and write the cross-attention
    from the executed action token to each modality (vision, GelSight, Evetac) as .rrd, .png,
    .csv and .html, with contact phases from the Evetac activation."""
    from mitas_data.evaluation.attention import AttentionConfig
    from mitas_data.viz.report import attention_report as make_report

    cfg = AttentionConfig(
        flow_steps=flow_steps, capture=capture, batch_size=batch_size, seed=seed, device=device
    )
    with progress_bar() as bar:
        job = bar.add_task("replaying the policy", total=None)
        files = make_report(
            run,
            episode,
            out,
            cfg,
            overwrite=overwrite,
            progress=lambda done, n: bar.update(job, completed=done, total=n),
        )
    for kind in ("rrd", "png", "csv", "html"):
        console.print(f"  {kind:<4} {getattr(files, kind)}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("attention-report")(attention_report)
