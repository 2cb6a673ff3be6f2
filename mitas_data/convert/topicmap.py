"""Which bag topic feeds which episode stream: ``STREAM=TOPIC`` pairs and TOML map files.

A map file (all keys optional but ``topic``)::

    [episode]                      # fields of the mitas.episode record
    task = "key_insertion"
    robot = "franka-fr3"
    control_rate_hz = 15.0         # rate of derived actions, Hz

    [streams.wrist]
    topic = "/camera/color/image_raw"
    resize = [320, 240]            # output width, height in px
    colour = "bgr"                 # the data's real channel order, when the encoding lies
    model = "RealSense D435"       # mitas.sensors <stream>.model
    rate_hz = 25.0                 # declared rate (default: the rate measured in the bag)

    [streams.evetac]
    topic = "/dvs/events"          # dvs_msgs/EventArray or event_camera_msgs/EventPacket (evt3)
    sensor_size = [640, 480]       # width, height (default: the messages' own)

    [streams.ee_pose]
    topic = "/tf"                  # PoseStamped, TransformStamped or tf2_msgs/TFMessage
    parent = "panda_link0"         # the transform's parent and child frames (tf: required)
    child = "panda_hand"

    [streams.gripper]
    topic = "/franka_gripper/joint_states"   # JointState, or std_msgs/Float32/Float64 (m)
    joints = ["panda_finger_joint1", "panda_finger_joint2"]  # summed (default: *finger*)
    scale = 1.0                    # width = value * scale (e.g. 0.001 for mm)
    closed_below = 0.04            # width under which `closed` is set, m
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mitas_data.episode.spec import STREAMS
from mitas_data.errors import ConfigError

COLOUR_ORDERS = ("rgb", "bgr")


@dataclass(frozen=True, slots=True)
class StreamOptions:
    """How one bag topic becomes one episode stream.

    Attributes:
        topic: the bag topic.
        resize: output (width, height) in px, or None to keep the size.
        colour: the data's channel order (``rgb``/``bgr``), overriding the message's encoding.
        model: sensor model for ``mitas.sensors``.
        serial: sensor serial for ``mitas.sensors``.
        rate_hz: declared rate, Hz; None = measured from the bag.
        sensor_size: event sensor (width, height) in px; None = from the messages.
        parent: parent frame of a transform (``TransformStamped``, tf).
        child: child frame of a transform.
        joints: gripper finger joints of a ``JointState``, summed; None = names with "finger".
        scale: gripper width = value × scale.
        closed_below: gripper widths below this are ``closed``, m.
    """

    topic: str
    resize: tuple[int, int] | None = None
    colour: str | None = None
    model: str = "unknown"
    serial: str = ""
    rate_hz: float | None = None
    sensor_size: tuple[int, int] | None = None
    parent: str | None = None
    child: str | None = None
    joints: tuple[str, ...] | None = None
    scale: float = 1.0
    closed_below: float = 0.04


@dataclass(frozen=True, slots=True)
class TopicMap:
    """Streams to convert and the episode record's fields from the map file."""

    streams: Mapping[str, StreamOptions] = field(default_factory=dict)
    episode: Mapping[str, Any] = field(default_factory=dict)

    def merged(self, other: TopicMap) -> TopicMap:
        """``other`` wins: a ``--topic`` pair replaces the map file's topic, keeping options."""
        streams = dict(self.streams)
        for name, opts in other.streams.items():
            streams[name] = replace(streams[name], topic=opts.topic) if name in streams else opts
        return TopicMap(streams, {**self.episode, **other.episode})


def _check_stream(name: str, where: str) -> None:
    if name not in STREAMS:
        raise ConfigError(f"unknown stream {name!r}; streams are {', '.join(STREAMS)}", field=where)


def parse_pairs(pairs: Iterable[str]) -> TopicMap:
    """``["wrist=/cam/image", ...]`` → a map without options."""
    streams: dict[str, StreamOptions] = {}
    for pair in pairs:
        name, sep, topic = pair.partition("=")
        name, topic = name.strip(), topic.strip()
        if not sep or not name or not topic:
            raise ConfigError(f"expected STREAM=TOPIC, got {pair!r}", field="--topic")
        _check_stream(name, "--topic")
        if name in streams:
            raise ConfigError(f"stream {name} is mapped twice", field="--topic")
        streams[name] = StreamOptions(topic=topic)
    return TopicMap(streams)


def _pair(value: Any, where: str) -> tuple[int, int]:
    if (
        not isinstance(value, list)
        or len(value) != 2
        or not all(isinstance(v, int) and v > 0 for v in value)
    ):
        raise ConfigError(f"expected [width, height] of positive ints, got {value!r}", field=where)
    return int(value[0]), int(value[1])


def _stream_options(name: str, table: Any) -> StreamOptions:
    where = f"streams.{name}"
    if not isinstance(table, dict) or not isinstance(table.get("topic"), str):
        raise ConfigError('needs a topic = "..." string', field=where)
    known = {
        "topic",
        "resize",
        "colour",
        "color",
        "model",
        "serial",
        "rate_hz",
        "sensor_size",
        "parent",
        "child",
        "joints",
        "scale",
        "closed_below",
    }
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"unknown key(s) {', '.join(unknown)}", field=where)
    colour = table.get("colour", table.get("color"))
    if colour is not None and colour not in COLOUR_ORDERS:
        raise ConfigError(f"colour must be one of {COLOUR_ORDERS}", field=f"{where}.colour")
    rate = table.get("rate_hz")
    if rate is not None and (not isinstance(rate, int | float) or rate <= 0):
        raise ConfigError("must be a positive number", field=f"{where}.rate_hz")
    for key in ("parent", "child"):
        if key in table and not isinstance(table[key], str):
            raise ConfigError("must be a frame name string", field=f"{where}.{key}")
    joints = table.get("joints")
    if joints is not None and (
        not isinstance(joints, list) or not joints or not all(isinstance(j, str) for j in joints)
    ):
        raise ConfigError("must be a list of joint names", field=f"{where}.joints")
    for key in ("scale", "closed_below"):
        value = table.get(key)
        if value is not None and (not isinstance(value, int | float) or value <= 0):
            raise ConfigError("must be a positive number", field=f"{where}.{key}")
    return StreamOptions(
        topic=table["topic"],
        parent=table.get("parent"),
        child=table.get("child"),
        joints=tuple(joints) if joints is not None else None,
        scale=float(table.get("scale", 1.0)),
        closed_below=float(table.get("closed_below", 0.04)),
        resize=_pair(table["resize"], f"{where}.resize") if "resize" in table else None,
        colour=colour,
        model=str(table.get("model", "unknown")),
        serial=str(table.get("serial", "")),
        rate_hz=float(rate) if rate is not None else None,
        sensor_size=(
            _pair(table["sensor_size"], f"{where}.sensor_size") if "sensor_size" in table else None
        ),
    )


def load_map(path: Path) -> TopicMap:
    """Read a TOML map file (format in the module docstring)."""
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as err:
        raise ConfigError(f"cannot read map file: {err.strerror}", path=path) from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}", path=path) from err
    tables = doc.get("streams", {})
    if not isinstance(tables, dict):
        raise ConfigError("[streams] must be a table", field="streams", path=path)
    streams = {}
    for name, table in tables.items():
        _check_stream(name, f"streams.{name}")
        streams[name] = _stream_options(name, table)
    episode = doc.get("episode", {})
    if not isinstance(episode, dict):
        raise ConfigError("[episode] must be a table", field="episode", path=path)
    return TopicMap(streams, episode)


def dump_map(
    streams: Mapping[str, str],
    *,
    comments: Mapping[str, str] | None = None,
    options: Mapping[str, Mapping[str, str]] | None = None,
) -> str:
    """A map file text for ``stream → topic`` with string options per stream (e.g. tf frames);
    used by ``inspect`` to suggest one."""
    lines = ["[episode]", 'task = "unknown"', "control_rate_hz = 15.0", ""]
    for name, topic in streams.items():
        note = (comments or {}).get(name)
        lines.append(f"[streams.{name}]" + (f"  # {note}" if note else ""))
        lines.append(f"topic = {_toml_str(topic)}")
        for key, value in (options or {}).get(name, {}).items():
            lines.append(f"{key} = {_toml_str(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'
