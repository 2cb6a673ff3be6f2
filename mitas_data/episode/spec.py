"""Episode format 2: stream names, topics, schemas, rates and metadata keys.

This module is the Python mirror of ``schemas/SPEC.md``; the two are kept in step by tests.
All times are int nanoseconds on the host clock (Unix epoch for real rigs, episode start = 0 is
*not* assumed: the sim starts at a fixed epoch so files are reproducible).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

PROFILE: Final = "mitas"
FORMAT_VERSION: Final = "2.0"
FORMAT_MAJOR: Final = 2
FORMAT_MINOR: Final = 0

#: Structured dtype of decoded Evetac events: absolute time (int ns), pixel (x, y) in sensor
#: coordinates, polarity 1 = ON (brighter), 0 = OFF (darker).
EVENT_DTYPE: Final = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "u1")])

#: Format 2 stores events inside a ``foxglove.PointCloud`` blob byte for byte as ``EVENT_DTYPE``
#: (13 bytes, little endian; PointCloud has no 64-bit integer type, so ``t`` is declared as the
#: fields ``t_lo`` u32 and ``t_hi`` i32), so reading a stream is a copy.
#:
#: Format 1 layout, still read: x u16, y u16, t u32 (microseconds after the message's
#: ``timestamp`` floored to a microsecond), p u8; 9 bytes, little endian.
PACKED_EVENT_DTYPE_V1: Final = np.dtype([("x", "<u2"), ("y", "<u2"), ("t", "<u4"), ("p", "u1")])


@dataclass(frozen=True, slots=True)
class StreamSpec:
    """One stream of an episode.

    Attributes:
        name: stream name used across the project (``wrist``, ``gelsight``, ...).
        topic: MCAP channel topic.
        schema: protobuf full name of the message type.
        kind: ``image``, ``events``, ``pose``, ``action`` or ``gripper``.
        nominal_rate_hz: the rate a rig is expected to declare (informative; the file's
            ``mitas.sensors`` record holds the declared rate that ``validate`` checks).
        frame_id: coordinate frame written in each message.
    """

    name: str
    topic: str
    schema: str
    kind: str
    nominal_rate_hz: float
    frame_id: str


WRIST = StreamSpec("wrist", "/wrist", "foxglove.CompressedImage", "image", 25.0, "wrist_camera")
GELSIGHT = StreamSpec("gelsight", "/gelsight", "foxglove.RawImage", "image", 25.0, "gelsight")
EVETAC = StreamSpec("evetac", "/evetac", "foxglove.PointCloud", "events", 1000.0, "evetac")
EVETAC_FRAMES = StreamSpec(
    "evetac_frames", "/evetac_frames", "foxglove.RawImage", "image", 200.0, "evetac"
)
EE_POSE = StreamSpec("ee_pose", "/ee_pose", "foxglove.PoseInFrame", "pose", 15.0, "base")
ACTION = StreamSpec("action", "/action", "mitas.v1.Action", "action", 15.0, "ee")
GRIPPER = StreamSpec("gripper", "/gripper", "mitas.v1.Gripper", "gripper", 15.0, "gripper")

STREAMS: Final[dict[str, StreamSpec]] = {
    s.name: s for s in (WRIST, GELSIGHT, EVETAC, EVETAC_FRAMES, EE_POSE, ACTION, GRIPPER)
}
TOPIC_TO_STREAM: Final[dict[str, str]] = {s.topic: s.name for s in STREAMS.values()}

#: Streams every valid episode holds; in addition at least one of ``EVENT_STREAMS``.
REQUIRED_STREAMS: Final = ("wrist", "gelsight", "ee_pose", "action")
EVENT_STREAMS: Final = ("evetac", "evetac_frames")

#: Integrated Evetac event image: grey level meaning "no event", step per event.
EVENT_FRAME_NEUTRAL: Final = 127
EVENT_FRAME_STEP: Final = 15

# --- metadata records (MCAP Metadata, string -> string) -------------------------------------

#: Written at the start of a recording (``validate`` requires it, so a killed file keeps it).
EPISODE_RECORD: Final = "mitas.episode"
EPISODE_KEYS: Final = (
    "format_version",  # "1.0"
    "task",  # task name, e.g. "key_insertion"
    "episode_index",  # int, index within its dataset
    "operator",  # who or what produced the actions ("expert:sim", "jdoe", "policy:RUN")
    "robot",  # robot model ("sim-4dof", "franka-fr3")
    "rig",  # rig name ("sim" or the rig config's name)
    "control_rate_hz",  # float, rate of the action stream
)
#: Written at the start: per-sensor model/serial/resolution and declared rate, keyed
#: ``<stream>.<field>``, e.g. ``gelsight.model``, ``gelsight.width``, ``evetac.rate_hz``.
SENSORS_RECORD: Final = "mitas.sensors"
SENSOR_FIELDS: Final = ("model", "serial", "width", "height", "rate_hz")
#: Free-form calibration values, ``<sensor>.<name>`` -> number as text.
CALIBRATION_RECORD: Final = "mitas.calibration"
#: Written when the episode ends: ``success`` ("true", "false" or "unknown"), ``duration_s``,
#: ``dropped.<stream>`` counts; ``recover`` writes ``recovered`` = "true".
OUTCOME_RECORD: Final = "mitas.outcome"
#: Outcome key of simulated-rig episodes: the contact force on the held object (N) at each
#: ``/ee_pose`` sample, comma-separated, one value per pose (privileged: read by ``mitas probe``).
CONTACT_FORCE_KEY: Final = "contact_force_n"
#: ``mitas.episode`` key of simulated-rig episodes: the task's physics revision
#: (``Task.revision``; absent in episodes recorded before it existed: revision 1).
TASK_REVISION_KEY: Final = "task_revision"

#: Attachments holding the no-contact reference frames (PNG, lossless).
GELSIGHT_REFERENCE: Final = "gelsight_reference.png"
EVETAC_REFERENCE: Final = "evetac_reference.png"
