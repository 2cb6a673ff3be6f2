"""Sources of the rig, one module per kind, built from ``[sources.NAME]`` tables.

| kind | module | streams |
|---|---|---|
| ``uvc`` | :mod:`.uvc` (OpenCV) | the table's stream (``wrist``) |
| ``gelsight_mini`` | :mod:`.uvc` (OpenCV, vendor crop/resize, reference) | ``gelsight`` |
| ``video`` / ``images`` | :mod:`.files` (dry run) | the table's stream |
| ``dvs`` | :mod:`.events` (dv-processing, optional) | ``evetac`` (+ ``evetac_frames``) |
| ``event_file`` | :mod:`.events` (NPZ, dry run) | ``evetac`` (+ ``evetac_frames``) |
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from ..base import Source
from ..config import SourceConfig
from .events import DvsCamera, EventFileSource
from .files import ImageFolderCamera, VideoFileCamera
from .uvc import UvcCamera, gelsight_mini

_KINDS: dict[str, tuple[Callable[..., Any], tuple[str, ...]]] = {
    "uvc": (UvcCamera, ("wrist", "gelsight")),
    "gelsight_mini": (gelsight_mini, ("gelsight",)),
    "video": (VideoFileCamera, ("wrist", "gelsight")),
    "images": (ImageFolderCamera, ("wrist", "gelsight")),
    "dvs": (DvsCamera, ("evetac",)),
    "event_file": (EventFileSource, ("evetac",)),
}
KINDS = tuple(_KINDS)


def build_source(cfg: SourceConfig, *, base: Path) -> Source:
    """The source of one ``[sources.NAME]`` table (``ConfigError`` on a bad table)."""
    entry = _KINDS.get(cfg.kind)
    if entry is None:
        raise cfg.table.error("kind", f"{cfg.kind!r} is not one of {', '.join(KINDS)}")
    make, names = entry
    if cfg.name not in names:
        raise cfg.table.error("kind", f"a {cfg.kind!r} source cannot feed {cfg.name!r}")
    return cast(Source, make(cfg, base=base))


__all__ = [
    "KINDS",
    "DvsCamera",
    "EventFileSource",
    "ImageFolderCamera",
    "UvcCamera",
    "VideoFileCamera",
    "build_source",
    "gelsight_mini",
]
