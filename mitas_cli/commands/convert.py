"""``mitas convert SOURCE... -o OUT``: ROS 1 / ROS 2 bags and event files into mitas episodes.

Sources run in parallel (``--jobs``) through :func:`mitas_data.convert.batch.convert_many`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import TaskID
from rich.table import Table

from mitas_data.convert import (
    ConvertOptions,
    TopicMap,
    dump_map,
    inspect_bag,
    load_map,
    parse_pairs,
)
from mitas_data.convert.batch import (
    EventFileOptions,
    Progress,
    convert_many,
    default_jobs,
    episode_name,
    is_event_file,
    source_paths,
)
from mitas_data.errors import UsageError

from .._console import console, err_console, progress_bar


def parse_images(pairs: list[str]) -> dict[str, Path]:
    """``["wrist=video.mp4", ...]`` → stream → path."""
    out: dict[str, Path] = {}
    for pair in pairs:
        name, sep, path = pair.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise UsageError(f"expected STREAM=PATH, got {pair!r}", hint="--images wrist=cam.mp4")
        out[name.strip()] = Path(path.strip())
    return out


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``"640x480"`` → (640, 480)."""
    if text is None:
        return None
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit() or int(w) < 1 or int(h) < 1:
        raise UsageError(f"expected WIDTHxHEIGHT, got {text!r}", hint="--sensor-size 640x480")
    return int(w), int(h)


def _inspect(bags: list[Path], out: Path | None) -> None:
    for bag in bags:
        found = inspect_bag(bag)
        topics, suggestion = found.topics, found.suggestion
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
        text = dump_map(suggestion, comments=found.comments, options=found.options)
        if out is None:
            console.print(text, highlight=False, markup=False)
        else:
            target = out / f"{Path(episode_name(bag)).stem}.toml" if len(bags) > 1 else out
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(text)
            console.print(f"suggested map written to {target}", highlight=False)


def convert(
    sources: Annotated[
        list[Path],
        typer.Argument(
            help="Bags (.bag files, ROS 2 bag folders), event files, or folders of them."
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--out",
            help="Output folder, or FILE.mcap for a single source (required unless --inspect; "
            "with --inspect: the map file to write).",
        ),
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
    split_topic: Annotated[
        str | None,
        typer.Option(
            help="std_msgs/Bool or Empty topic marking episode starts (Bool false: ends)."
        ),
    ] = None,
    split_gap: Annotated[
        float | None,
        typer.Option(help="Start a new episode where all mapped streams pause longer, s."),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option("--jobs", "-j", help="Parallel conversions (default min(4, CPUs))."),
    ] = None,
    images: Annotated[
        list[str] | None,
        typer.Option("--images", help="Event files: STREAM=PATH image source, repeatable."),
    ] = None,
    sensor_size: Annotated[
        str | None, typer.Option(help="Event files: sensor WIDTHxHEIGHT in px.")
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace existing episodes.")] = False,
) -> None:
    """Convert ROS bags and event files into mitas episodes (one per source, or split by a
    topic or time gaps); each is validated afterwards, and failed sources are listed while the
    others convert."""
    paths = source_paths(sources)
    if do_inspect:
        bags = [p for p in paths if not is_event_file(p)]
        if not bags:
            raise UsageError("--inspect lists the topics of bags; no bag given")
        _inspect(bags, out)
        return
    if out is None:
        raise UsageError("give the output folder (or FILE.mcap for one source) with -o PATH")
    if jobs is not None and jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    tmap = load_map(map_file) if map_file is not None else TopicMap()
    tmap = tmap.merged(parse_pairs(topic or []))
    opts = ConvertOptions(
        control_rate_hz=control_rate,
        overwrite=overwrite,
        split_topic=split_topic,
        split_gap_s=split_gap,
    )
    events = EventFileOptions(parse_images(images or []) or None, parse_size(sensor_size))
    with progress_bar() as progress:
        n_jobs = min(jobs or default_jobs(), len(paths))
        files = progress.add_task(f"sources ({n_jobs} at a time)", total=len(paths))
        bars: dict[int, TaskID] = {}
        ended: set[int] = set()

        def show(p: Progress) -> None:
            if p.index in ended:
                return
            if p.finished:
                ended.add(p.index)
                if p.index in bars:
                    progress.remove_task(bars.pop(p.index))
                progress.advance(files)
                return
            if p.index not in bars:
                bars[p.index] = progress.add_task(f"  {p.source.name}", total=p.total)
            progress.update(bars[p.index], completed=p.done, total=p.total)

        batch = convert_many(
            paths, out, tmap, options=opts, events=events, jobs=jobs, on_progress=show
        )
    for r in batch.results:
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
    for f in batch.failures:
        hint = f" (hint: {f.hint})" if f.hint else ""
        err_console.print(f"[bold red]failed[/] {f.path}: {f.render()}{hint}", highlight=False)
    valid = sum(1 for r in batch.results if not r.problems)
    console.print(
        f"{valid} valid episode(s) from {len(paths) - len(batch.failures)} of {len(paths)} "
        f"source(s); {len(batch.failures)} failed",
        highlight=False,
    )
    if not batch.ok:
        raise typer.Exit(code=1)


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)
