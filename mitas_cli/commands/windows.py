"""``mitas windows PATH...``: cut training windows, report their count, shapes and statistics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from mitas_data.data.windows import WindowConfig

from .._console import console


def windows(
    paths: Annotated[
        list[Path], typer.Argument(help="Episode files or folders.", show_default=False)
    ],
    json_out: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    sensors: Annotated[str, typer.Option(help="Sensor subset: V, V+G, V+E or V+G+E.")] = "V+G+E",
    evetac_source: Annotated[
        str, typer.Option(help="Evetac input: 'events' (raw, binned) or 'frames'.")
    ] = "events",
    window_ms: Annotated[
        float, typer.Option(min=0.1, help="Observation window length, ms.")
    ] = 60.0,
    horizon: Annotated[int, typer.Option(min=1, help="Action chunk length H.")] = 16,
    event_scale: Annotated[
        float,
        typer.Option(
            min=1e-6,
            help="Value of one event in a stacked frame.",
            show_default=f"{WindowConfig().event_scale:.4g} = 1/17",
        ),
    ] = WindowConfig().event_scale,
    start_policy: Annotated[
        str, typer.Option(help="Episode start: 'repeat' first frames or 'drop' early steps.")
    ] = "repeat",
    split: Annotated[str, typer.Option(help="Episodes: all, train or val.")] = "all",
    val_fraction: Annotated[float, typer.Option(help="Share of episodes in val.")] = 0.1,
    seed: Annotated[int, typer.Option(help="Seed of the episode split.")] = 0,
    cache_dir: Annotated[
        Path | None, typer.Option(help="Window cache (default $MITAS_CACHE_DIR or ~/.cache).")
    ] = None,
    skip_missing: Annotated[
        bool, typer.Option(help="Skip (with a warning) episodes lacking a selected sensor.")
    ] = False,
) -> None:
    """Cut 0.06 s training windows from episodes (building the cache on first use) and print
    the window count, per-key shapes, normalisation statistics and the parameters used."""
    from mitas_data.data.dataset import WindowDataset  # torch is imported only when needed

    config = WindowConfig(
        window_ns=round(window_ms * 1e6),
        horizon=horizon,
        event_scale=event_scale,
        evetac_source=evetac_source,  # type: ignore[arg-type]  # checked by WindowConfig
        start_policy=start_policy,  # type: ignore[arg-type]
    )
    ds = WindowDataset(
        paths,
        sensors=sensors,
        config=config,
        split=split,  # type: ignore[arg-type]
        val_fraction=val_fraction,
        seed=seed,
        cache_dir=cache_dir,
        on_missing="skip" if skip_missing else "error",
    )
    desc = ds.describe()
    report: dict[str, Any] = {
        "count": desc["count"],
        "shapes": desc["shapes"],
        "stats": ds.stats.to_dict(),
        "params": {
            **desc["config"],
            "sensors": desc["sensors"],
            "split": split,
            "val_fraction": val_fraction,
            "seed": seed,
        },
        "episodes": [str(p) for p in ds.episodes],
    }
    if json_out:
        print(json.dumps(report))
    else:
        render(report)


def render(report: dict[str, Any]) -> None:
    p = report["params"]
    console.print(
        f"[bold]{report['count']}[/] windows from {len(report['episodes'])} episode(s)  "
        f"sensors [cyan]{'+'.join(p['sensors'])}[/]  window {p['window_ns'] / 1e6:g} ms  "
        f"H={p['horizon']}  evetac from {p['evetac_source']}  "
        f"start policy {p['start_policy']}",
        highlight=False,
    )
    table = Table(box=None, pad_edge=False)
    for col in ("key", "shape", "ch", "mean", "std", "min", "max"):
        table.add_column(col, justify="left" if col in ("key", "shape") else "right")
    stats = report["stats"]
    for key, shape in report["shapes"].items():
        s = stats["action"] if key == "action" else stats["images"].get(key)
        dims = "×".join(map(str, shape))
        if not s:
            table.add_row(key, dims, "", "", "", "", "")
            continue
        for c in range(len(s["mean"])):
            cells = [f"{s[f][c]:.4g}" for f in ("mean", "std", "min", "max")]
            table.add_row(key if c == 0 else "", dims if c == 0 else "", str(c), *cells)
    console.print(table)
    console.print("  [dim]action statistics are raw deltas (m, rad); images in model units[/]")


def register(app: typer.Typer) -> None:
    app.command("windows")(windows)
