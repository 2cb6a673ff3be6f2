"""``mitas export lerobot EPISODES... -o OUT``: mitas episodes → one LeRobot v3.0 dataset;
``mitas export onnx RUN -o policy.onnx``: a trained policy → one ONNX graph."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from mitas_data.episode.validate import episode_files
from mitas_data.errors import UsageError
from mitas_data.export import export_lerobot
from mitas_data.export.lerobot import DATA_FILES_SIZE_IN_MB, VIDEO_FILES_SIZE_IN_MB
from mitas_data.sensors import sensors_label

from .._console import console, progress_bar

export_app = typer.Typer(
    name="export",
    help="Write mitas episodes in other dataset formats, trained policies as ONNX.",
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
    task_text: Annotated[
        list[str] | None,
        typer.Option(
            "--task-text",
            metavar="TASK=TEXT",
            help="Instruction stored for a task id, repeatable (default for the sim tasks, "
            "e.g. key_insertion='insert the key into the lock').",
        ),
    ] = None,
    event_counts: Annotated[
        bool | None,
        typer.Option(
            "--event-counts/--no-event-counts",
            help="Write observation.evetac.counts: every raw event of each frame's interval "
            "as ON/OFF counts per pixel (default: when every episode has raw events).",
            show_default=False,
        ),
    ] = None,
    data_file_mb: Annotated[
        float, typer.Option(metavar="MB", help="Episodes per data file until it exceeds this.")
    ] = DATA_FILES_SIZE_IN_MB,
    video_file_mb: Annotated[
        float, typer.Option(metavar="MB", help="Episodes per video file until it exceeds this.")
    ] = VIDEO_FILES_SIZE_IN_MB,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing dataset.")] = False,
) -> None:
    """Export episodes as a LeRobot v3.0 dataset (parquet, mp4, meta/info.json, stats), packed
    as LeRobot's writer packs it; GelSight and Evetac videos near-lossless, every event in
    observation.evetac.counts (see docs/export.md)."""
    files = episode_files(episodes, required=True)
    chosen = [s.strip() for s in streams.split(",") if s.strip()] if streams is not None else None
    texts: dict[str, str] = {}
    for pair in task_text or []:
        task_id, sep, text = pair.partition("=")
        if not sep or not task_id.strip() or not text.strip():
            raise UsageError(f"--task-text takes TASK=TEXT, got {pair!r}")
        texts[task_id.strip()] = text.strip()
    with progress_bar() as progress:
        task = progress.add_task("episodes", total=len(files))
        result = export_lerobot(
            files,
            out,
            fps=fps,
            streams=chosen,
            overwrite=overwrite,
            robot_type=robot_type,
            task_text=texts,
            event_counts=event_counts,
            data_file_mb=data_file_mb,
            video_file_mb=video_file_mb,
            on_episode=lambda done, total: progress.update(task, completed=done, total=total),
        )
    console.print(
        f"[green]ok[/] {result.root}: {result.episodes} episode(s), {result.frames} frames at "
        f"{fps} fps, videos {', '.join(result.streams) or 'none'}"
        + (", event counts" if result.event_counts else "")
        + f" ({result.seconds:.2f} s)",
        highlight=False,
    )


@export_app.command("onnx")
def onnx(
    run: Annotated[
        Path, typer.Argument(help="Run folder (or checkpoint folder).", show_default=False)
    ],
    out: Annotated[Path, typer.Option("-o", "--out", help="The .onnx file to write.")],
    flow_steps: Annotated[
        int, typer.Option(min=1, metavar="K", help="Euler steps unrolled in the graph.")
    ] = 10,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing file.")] = False,
) -> None:
    """Export the deployed policy as one ONNX graph (encoder, K Euler steps, de-normalisation;
    inputs in the model's units, see docs/deploy.md), checked against PyTorch with ONNX Runtime;
    run it with `mitas eval policy.onnx --sim` or `--rig FILE.toml`."""
    from mitas_data.evaluation.onnx_export import export_onnx

    with progress_bar() as progress:
        progress.add_task("export onnx", total=None)
        result = export_onnx(run, out, flow_steps=flow_steps, overwrite=overwrite)
    console.print(
        f"[green]ok[/] {result.path}: {sensors_label(result.sensors)}, K = {result.flow_steps}, "
        f"{result.bytes / 1e6:.1f} MB, "
        f"max |ONNX - torch| {result.max_abs_diff:.1e} "
        "(normalised actions)",
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    app.add_typer(export_app, name="export")
