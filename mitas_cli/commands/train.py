"""``mitas train DATA... --out RUN``: train a policy on episode files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.progress import BarColumn, TextColumn, TimeRemainingColumn

from .._console import LogProgress, console, err_console


def train(
    data: Annotated[
        list[Path], typer.Argument(help="Episode files or folders.", show_default=False)
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Run folder.")],
    model: Annotated[str | None, typer.Option(help="mitas, sparsh-x, vit or vit-cnn.")] = None,
    sensors: Annotated[str | None, typer.Option(help="V, V+G, V+E or V+G+E.")] = None,
    cotrain: Annotated[bool | None, typer.Option(help="Evetac in training only.")] = None,
    preset: Annotated[str | None, typer.Option(help="tiny (CPU-sized) or paper.")] = None,
    steps: Annotated[int | None, typer.Option(help="Optimiser steps.")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Global batch size.")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of everything random.")] = None,
    init_from: Annotated[
        Path | None,
        typer.Option(
            help="Warm start: copy the weights of this run that fit (same names and shapes), "
            "e.g. V+G+E from a trained V+G; Evetac's branch starts fresh.",
            show_default=False,
        ),
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="TOML file with any of these options.")
    ] = None,
    device: Annotated[str, typer.Option(help="cpu, cuda, or auto.")] = "auto",
    threads: Annotated[
        int | None, typer.Option(min=1, help="Torch CPU threads (default: torch's choice).")
    ] = None,
    resume: Annotated[bool, typer.Option(help="Continue the run in --out.")] = False,
    force: Annotated[bool, typer.Option(help="Start over in a folder that holds a run.")] = False,
) -> None:
    """Train with the paper's recipe (metrics: RUN/metrics.jsonl, checkpoints: RUN/checkpoints)."""
    import torch

    if threads is not None:
        torch.set_num_threads(threads)

    from mitas_data.training.config import TrainConfig
    from mitas_data.training.loop import train as run_training

    given: dict[str, Any] = {
        k: v
        for k, v in dict(
            model=model,
            sensors=sensors,
            cotrain=cotrain,
            preset=preset,
            steps=steps,
            batch_size=batch_size,
            seed=seed,
            init_from=None if init_from is None else str(init_from),
        ).items()
        if v is not None
    }
    if resume and config is None and (out / "config.json").exists():
        import json

        cfg = TrainConfig.from_dict({**json.loads((out / "config.json").read_text()), **given})
    else:
        cfg = TrainConfig.from_toml(config, **given) if config else TrainConfig.from_dict(given)
    dev = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
    columns = (
        TextColumn("step {task.completed}/{task.total}"),
        BarColumn(),
        TextColumn(
            "loss {task.fields[loss]:.4f}  val {task.fields[val]}  {task.fields[sps]:.0f} samples/s"
        ),
        TimeRemainingColumn(),
    )
    bar = LogProgress(*columns, console=err_console)  # started at the first step, after data checks
    job = bar.add_task("train", total=cfg.steps, loss=float("nan"), val="-", sps=0.0)

    def on_step(m: Any) -> None:
        if not bar.live.is_started:
            bar.start()
        val = f"{m.val_loss:.4f}" if m.val_loss is not None else bar.tasks[0].fields["val"]
        bar.update(job, completed=m.step, loss=m.loss, val=val, sps=m.samples_per_s)

    try:
        result = run_training(
            data, out, cfg, resume=resume, force=force, device=dev, on_step=on_step
        )
    finally:
        if bar.live.is_started:
            bar.stop()
    p = result.parameters
    val = "-" if result.final_val_loss is None else f"{result.final_val_loss:.4f}"
    console.print(
        f"trained {cfg.model_config().label()} ({p['total']:,} parameters) for "
        f"{result.steps} steps: loss {result.final_loss:.4f}, val {val}",
        highlight=False,
    )
    console.print(
        f"checkpoint: {result.checkpoint}\nmetrics: {out / 'metrics.jsonl'}", highlight=False
    )


def register(app: typer.Typer) -> None:
    app.command("train")(train)
