"""The default Rerun blueprint: one tab per episode, images on the left, 3D path and plots right."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import rerun.blueprint as rrb

from .episode import TIMELINE


@dataclass(frozen=True, slots=True)
class EpisodeLayout:
    """Which views an episode's tab gets: its entity ``prefix`` and the streams it has."""

    prefix: str
    title: str
    streams: frozenset[str]
    attention: bool = False


def _trail(ns: int) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(nanos=-int(ns)),
        end=rrb.TimeRangeBoundary.cursor_relative(nanos=0),
    )


def episode_view(layout: EpisodeLayout, *, event_trail_ns: int) -> rrb.Container:
    """The tab of one episode."""
    p, has = layout.prefix, layout.streams
    images: list[rrb.View] = []
    if "wrist" in has:
        images.append(rrb.Spatial2DView(origin=f"{p}/wrist", name="wrist RGB"))
    if "gelsight" in has:
        images.append(rrb.Spatial2DView(origin=f"{p}/gelsight/raw", name="GelSight"))
        images.append(
            rrb.Spatial2DView(origin=f"{p}/gelsight/difference", name="GelSight − reference")
        )
    if "evetac_frames" in has:
        images.append(rrb.Spatial2DView(origin=f"{p}/evetac/frames", name="Evetac frames"))
    if "evetac" in has:
        images.append(
            rrb.Spatial2DView(
                origin=f"{p}/evetac/events",
                name=f"Evetac events (last {event_trail_ns / 1e6:g} ms)",
                time_ranges=[_trail(event_trail_ns)],
            )
        )
    plots: list[rrb.View] = []
    if "ee_pose" in has:
        plots.append(rrb.Spatial3DView(origin=f"{p}/robot", name="end-effector path"))
    if layout.attention:
        plots.append(rrb.TimeSeriesView(origin=f"{p}/attention", name="cross-attention"))
    if has & {"evetac", "evetac_frames"}:
        plots.append(rrb.TimeSeriesView(origin=f"{p}/evetac/activation", name="Evetac activation"))
    if "action" in has:
        plots.append(rrb.TimeSeriesView(origin=f"{p}/action", name="actions"))
    if "gripper" in has:
        plots.append(rrb.TimeSeriesView(origin=f"{p}/gripper", name="gripper"))
    plots.append(rrb.TextDocumentView(origin=f"{p}/info", name="episode"))
    left = rrb.Grid(*images, grid_columns=2) if images else rrb.Vertical()
    return rrb.Horizontal(left, rrb.Vertical(*plots), column_shares=[3, 2], name=layout.title)


def default_blueprint(layouts: Sequence[EpisodeLayout], *, event_trail_ns: int) -> rrb.Blueprint:
    """One tab per episode (a single episode gets its layout directly)."""
    tabs = [episode_view(lay, event_trail_ns=event_trail_ns) for lay in layouts]
    root: rrb.Container = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs, active_tab=0)
    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded"),
    )
