"""Episode files (format 2; format 1 read too): writing, reading, validating and recovering.

See ``schemas/SPEC.md`` for the format itself.
"""

from .metadata import EpisodeInfo, SensorInfo
from .reader import (
    ActionSeries,
    EpisodeReader,
    GripperSeries,
    ImageSeries,
    PoseSeries,
    StreamInfo,
)
from .spec import EVENT_DTYPE, FORMAT_VERSION, PROFILE, STREAMS
from .writer import EpisodeWriter, partial_path

__all__ = [
    "EVENT_DTYPE",
    "FORMAT_VERSION",
    "PROFILE",
    "STREAMS",
    "ActionSeries",
    "EpisodeInfo",
    "EpisodeReader",
    "EpisodeWriter",
    "GripperSeries",
    "ImageSeries",
    "PoseSeries",
    "SensorInfo",
    "StreamInfo",
    "partial_path",
]
