"""Converters between mitas episodes and other recording formats (ROS bags, ...)."""

from .rosbag import (
    BagInspection,
    ConvertOptions,
    ConvertResult,
    TopicStats,
    convert_bag,
    convert_bag_episodes,
    inspect,
    inspect_bag,
    suggest_map,
)
from .topicmap import StreamOptions, TopicMap, dump_map, load_map, parse_pairs

__all__ = [
    "BagInspection",
    "ConvertOptions",
    "ConvertResult",
    "StreamOptions",
    "TopicMap",
    "TopicStats",
    "convert_bag",
    "convert_bag_episodes",
    "dump_map",
    "inspect",
    "inspect_bag",
    "load_map",
    "parse_pairs",
    "suggest_map",
]
from .eventfiles import EVENT_FILE_SUFFIXES, convert_event_file  # noqa: F401
