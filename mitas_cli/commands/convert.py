"""``mitas convert BAG... -o OUT``: ROS 1 / ROS 2 bags into mitas episodes, one bag each.

Register in ``mitas_cli/main.py`` with ``convert.register(app)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import TaskID
from rich.table import Table

from mitas_data.convert import (
    ConvertOptions,
    ConvertResult,
    TopicMap,
    convert_bag,
    dump_map,
    inspect,
    load_map,
    parse_pairs,
)
from mitas_data.errors import MitasError, UsageError

from .._console import console, err_console, progress_bar


def bag_paths(paths: list[Path]) -> list[Path]:
    """Expand arguments: ``.bag`` files and ROS 2 bag folders as given; other folders into the
    bags they hold (sorted)."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir() and not (p / "metadata.yaml").exists():
            found = sorted(p.rglob("*.bag")) + sorted(m.parent for m in p.rglob("metadata.yaml"))
            if not found:
                raise UsageError(f"no bags under {p}")
            out += sorted(found)
        else:
            out.append(p)
    return out


def episode_name(bag: Path) -> str:
    """Output file name of a bag: its stem (``run3.bag`` → ``run3.mcap``, folder ``run3/`` too)."""
    return (bag.stem if bag.suffix == ".bag" else bag.name) + ".mcap"


def _inspect(bags: list[Path], out: Path | None) -> None:
    for bag in bags:
        topics, suggestion = inspect(bag)
        table = Table(title=str(bag), title_justify="left")
        for col in ("topic", "type", "count", "rate Hz", "stream"):
            table.add_column(
                col, justify="right" if col in ("count", "rate Hz") else "left", overflow="fold"
            )
        streams = {t: s for s, t in suggestion.items()}
        for t in topics:
            table.add_row(
                t.topic, t.msgtype, str(t.count), f"{t.rate_hz:.2f}", streams.get(t.topic, "")
            )
        console.print(table)
        text = dump_map(suggestion)
        if out is None:
            console.print(text, highlight=False, markup=False)
        else:
            target = out / f"{Path(episode_name(bag)).stem}.toml" if len(bags) > 1 else out
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(text)
            console.print(f"suggested map written to {target}", highlight=False)


def convert(
    bags: Annotated[
        list[Path], typer.Argument(help="Bags: .bag files, ROS 2 bag folders, folders of bags.")
    ],
    out: Annotated[
        Path | None,
        typer.Option("-o", "--out", help="Output folder (with --inspect: the map file to write)."),
    ] = None,
    map_file: Annotated[
        Path | None, typer.Option("--map", help="TOML map: streams, topics, per-stream options.")
    ] = None,
    topic: Annotated[
        list[str] | None,
        typer.Option("--topic", help="STREAM=TOPIC, repeatable; overrides the map's topic."),
    ] = None,
    do_inspect: Annotated[
        bool, typer.Option("--inspect", help="List topics, types, counts, rates; suggest a map.")
    ] = False,
    control_rate: Annotated[
        float | None, typer.Option(help="Rate of actions derived from poses, Hz.")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace existing episodes.")] = False,
) -> None:
    """Convert ROS bags into mitas episodes (one per bag); each is validated afterwards, and
    failed bags are listed while the others convert."""
    paths = bag_paths(bags)
    if do_inspect:
        _inspect(paths, out)
        return
    if out is None:
        raise UsageError("give the output folder with -o OUT")
    tmap = load_map(map_file) if map_file is not None else TopicMap()
    tmap = tmap.merged(parse_pairs(topic or []))
    if not tmap.streams:
        raise UsageError(
            "no streams mapped", hint="give --topic STREAM=TOPIC or --map; see --inspect"
        )
    names = [episode_name(b) for b in paths]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise UsageError(f"several bags would become {', '.join(dupes)}")
    done: list[ConvertResult] = []
    failed: list[tuple[Path, str]] = []
    with progress_bar() as progress:
        files = progress.add_task("bags", total=len(paths))
        for index, (bag, name) in enumerate(zip(paths, names, strict=True)):
            task = progress.add_task(f"  {bag.name}", total=None)

            def step(n: int, total: int, task: TaskID = task) -> None:
                progress.update(task, completed=n, total=total)

            opts = ConvertOptions(
                episode_index=index, control_rate_hz=control_rate, overwrite=overwrite
            )
            try:
                done.append(convert_bag(bag, out / name, tmap, options=opts, on_message=step))
            except MitasError as err:
                why = err.render().removeprefix(f"{bag}: ").removeprefix(f"{bag}, ")
                failed.append((bag, why + (f" (hint: {err.hint})" if err.hint else "")))
            progress.remove_task(task)
            progress.advance(files)
    for r in done:
        mb = r.bytes_in / 1e6
        status = "[green]ok[/]" if not r.problems else "[yellow]invalid[/]"
        console.print(
            f"{status} {r.bag} → {r.path}: "
            + ", ".join(f"{s} {n}" for s, n in sorted(r.counts.items()))
            + f"; {r.events} events; {mb:.1f} MB in {r.seconds:.2f} s",
            highlight=False,
        )
        for p in r.problems:
            err_console.print(f"  {p}", highlight=False)
    for bag, why in failed:
        err_console.print(f"[bold red]failed[/] {bag}: {why}", highlight=False)
    valid = sum(1 for r in done if not r.problems)
    console.print(f"{valid} of {len(paths)} bag(s) converted into valid episodes", highlight=False)
    if valid < len(paths):
        raise typer.Exit(code=1)


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)
