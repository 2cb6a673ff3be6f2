"""Converters between mitas episodes and other recording formats (ROS bags, ...)."""

from .rosbag import (
    ConvertOptions,
    ConvertResult,
    TopicStats,
    convert_bag,
    convert_bag_episodes,
    inspect,
    suggest_map,
)
from .topicmap import StreamOptions, TopicMap, dump_map, load_map, parse_pairs

__all__ = [
    "ConvertOptions",
    "ConvertResult",
    "StreamOptions",
    "TopicMap",
    "TopicStats",
    "convert_bag",
    "convert_bag_episodes",
    "dump_map",
    "inspect",
    "load_map",
    "parse_pairs",
    "suggest_map",
]
from .eventfiles import EVENT_FILE_SUFFIXES, convert_event_file  # noqa: F401
