"""Episodes in the Rerun viewer: ``visualize([ep.mcap, ...], save="out.rrd")``.

Every stream on one timeline, laid out by a default blueprint (one tab per episode); see
:mod:`mitas_data.viz.episode` for the entities. Episodes are logged one after the other and
each one slice at a time, so several long episodes fit in one recording without being held in
memory together. Importing this package imports rerun (``import mitas_data`` alone does not).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from mitas_data.episode import EpisodeReader
from mitas_data.errors import UsageError
from mitas_data.outputs import atomic_output, refuse_existing

from .blueprint import EpisodeLayout, default_blueprint
from .episode import TIMELINE, EpisodeLogger, LoggedEpisode, VizConfig, entity_name

__all__ = [
    "TIMELINE",
    "EpisodeLayout",
    "EpisodeLogger",
    "LoggedEpisode",
    "VizConfig",
    "default_blueprint",
    "entity_name",
    "layouts_for",
    "open_recording",
    "visualize",
]

APPLICATION_ID = "mitas"


def layouts_for(
    paths: Sequence[Path], *, attention: bool = False
) -> list[tuple[Path, str, EpisodeLayout]]:
    """(path, entity name, layout) of each episode, from the file indexes (nothing decoded)."""
    out: list[tuple[Path, str, EpisodeLayout]] = []
    names: list[str] = []
    for path in paths:
        with EpisodeReader(path) as ep:
            streams = frozenset(s for s, v in ep.streams.items() if v.count)
            name = entity_name(Path(path), names)
            names.append(name)
            title = f"{name} · {ep.info.task}"
        out.append((Path(path), name, EpisodeLayout(f"/{name}", title, streams, attention)))
    return out


def open_recording(
    layouts: Sequence[EpisodeLayout],
    *,
    save: Path | None,
    config: VizConfig,
    recording_id: str | None = None,
    spawn: bool = True,
) -> rr.RecordingStream:
    """A recording stream with the default blueprint, saving to ``save`` or, without it,
    streaming to a newly spawned viewer (``spawn``) or to nothing (tests)."""
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, send_properties=False)
    blueprint = default_blueprint(layouts, event_trail_ns=config.event_trail_ns)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(save, default_blueprint=blueprint)
    elif spawn:
        _spawn_viewer(rec, blueprint)
    return rec


def _spawn_viewer(rec: rr.RecordingStream, blueprint: rrb.Blueprint) -> None:
    """Start the viewer of the installed rerun-sdk (its ``rerun`` beside this Python)."""
    hint = "save the recording instead (--save OUT.rrd) and open it where there is a screen"
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise UsageError("cannot open the Rerun viewer: no display (DISPLAY is unset)", hint=hint)
    here = str(Path(sys.executable).parent)
    if shutil.which("rerun") is None and (Path(here) / "rerun").exists():
        os.environ["PATH"] = here + os.pathsep + os.environ.get("PATH", "")
    try:
        rec.spawn(default_blueprint=blueprint)
    except Exception as err:  # no viewer binary, ...
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UsageError(f"cannot start the Rerun viewer: {first}", hint=hint) from err


def visualize(
    paths: Sequence[str | os.PathLike[str]],
    *,
    save: str | os.PathLike[str] | None = None,
    config: VizConfig | None = None,
    spawn: bool = True,
    overwrite: bool = False,
    progress: Callable[[LoggedEpisode], None] | None = None,
) -> list[LoggedEpisode]:
    """Log episodes into one recording: saved to ``save`` (``.rrd``) or shown in a new viewer.

    An existing ``save`` file is refused unless ``overwrite``; the recording is written under a
    temporary name and renamed when complete (:mod:`mitas_data.outputs`)."""
    if not paths:
        raise UsageError("no episode files given")
    cfg = config or VizConfig()
    target = Path(save) if save is not None else None
    if target is not None and target.suffix != ".rrd":
        raise UsageError("the recording must be saved as a .rrd file", path=target)
    if target is not None:
        refuse_existing([target], overwrite=overwrite)
    plan = layouts_for([Path(p) for p in paths])
    with contextlib.ExitStack() as stack:
        tmp = stack.enter_context(atomic_output(target)) if target is not None else None
        rec = open_recording([lay for _, _, lay in plan], save=tmp, config=cfg, spawn=spawn)
        logger = EpisodeLogger(rec, cfg)
        logged: list[LoggedEpisode] = []
        try:
            for path, name, _ in plan:
                done = logger.log(path, name)
                rec.flush()
                logged.append(done)
                if progress:
                    progress(done)
        finally:
            rec.flush()
            rec.disconnect()
    return logged
