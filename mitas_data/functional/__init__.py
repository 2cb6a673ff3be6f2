"""Every pure kernel of mitas (no torch, no file access, no state): arrays and int ns in, arrays
out. Wrappers with state or I/O (datasets, the live buffer, the event packetizer, viz) call these.

* :mod:`.events` — raw events → fixed-edge, polarity-signed time bins at output resolution;
  Evetac-style integrated event images.
* :mod:`.frames` — uniform sample times, latest-frame lookup, resizing, cropping, value mapping,
  skipped-frame counts.
* :mod:`.actions` — action chunks with padding mask, min-max normalisation, per-step limits.
* :mod:`.activation` — Evetac activation, contact phases, event counts per period, GelSight
  difference images (what ``mitas viz`` and the attention report plot).
"""

from mitas_data.functional.actions import (
    MAX_STEP_M,
    MAX_STEP_RAD,
    action_chunks,
    clip_delta,
    minmax_normalize,
    minmax_unnormalize,
)
from mitas_data.functional.events import (
    DEFAULT_EVENT_SCALE,
    bin_edges,
    check_sorted,
    counts_to_frames,
    integrate_frames,
    polarity_counts,
    signed_event_counts,
    split_events,
    stack_events,
)
from mitas_data.functional.frames import (
    crop_resize,
    event_frames_to_signed,
    frames_skipped,
    latest_at_or_before,
    resize_frames,
    sample_times,
    stack_unit,
)

__all__ = [
    "DEFAULT_EVENT_SCALE",
    "MAX_STEP_M",
    "MAX_STEP_RAD",
    "action_chunks",
    "bin_edges",
    "check_sorted",
    "clip_delta",
    "counts_to_frames",
    "crop_resize",
    "event_frames_to_signed",
    "frames_skipped",
    "integrate_frames",
    "latest_at_or_before",
    "minmax_normalize",
    "minmax_unnormalize",
    "polarity_counts",
    "resize_frames",
    "sample_times",
    "signed_event_counts",
    "split_events",
    "stack_events",
    "stack_unit",
]
