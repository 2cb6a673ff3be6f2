"""Converters into mitas episodes: ROS 1 / ROS 2 bags (``convert_bag``) and event files
(``convert_event_file``: AEDAT4, Prophesee EVT2/EVT3/DAT, HDF5, NPZ). Out of mitas:
:mod:`mitas_data.export`."""

from .eventfiles import EVENT_FILE_SUFFIXES, convert_event_file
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
    "EVENT_FILE_SUFFIXES",
    "BagInspection",
    "ConvertOptions",
    "ConvertResult",
    "StreamOptions",
    "TopicMap",
    "TopicStats",
    "convert_bag",
    "convert_bag_episodes",
    "convert_event_file",
    "dump_map",
    "inspect",
    "inspect_bag",
    "load_map",
    "parse_pairs",
    "suggest_map",
]
