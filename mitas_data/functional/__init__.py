"""Pure numpy kernels behind windowing (no torch, no file access): array in, array out.

* :mod:`.events` — raw events → fixed-edge, polarity-signed time bins at output resolution.
* :mod:`.frames` — uniform sample times, latest-frame lookup, resizing, value mapping.
* :mod:`.actions` — action chunks with padding mask, min-max normalisation.
"""

from mitas_data.functional.actions import action_chunks, minmax_normalize, minmax_unnormalize
from mitas_data.functional.events import (
    DEFAULT_EVENT_SCALE,
    bin_edges,
    check_sorted,
    counts_to_frames,
    signed_event_counts,
    split_events,
    stack_events,
)
from mitas_data.functional.frames import (
    event_frames_to_signed,
    latest_at_or_before,
    resize_frames,
    sample_times,
    stack_unit,
)

__all__ = [
    "DEFAULT_EVENT_SCALE",
    "action_chunks",
    "bin_edges",
    "check_sorted",
    "counts_to_frames",
    "event_frames_to_signed",
    "latest_at_or_before",
    "minmax_normalize",
    "minmax_unnormalize",
    "resize_frames",
    "sample_times",
    "signed_event_counts",
    "split_events",
    "stack_events",
    "stack_unit",
]
