"""Real (and dry-run) rigs: devices behind small protocols, a threaded recording loop with
bounded queues and one writer, and closed-loop policy runs on a rig. See ``docs/rig.md``.

    from mitas_data.rig import load_rig_config, record_rig
    cfg = load_rig_config("examples/rigs/dry-run.toml")
    episodes = record_rig(cfg, "data/", episodes=1, duration_s=3.0)

Device drivers are optional extras imported only when a device needs them: ``mitas[dv]``
(dv-processing), ``mitas[franka]`` (franky), ``mitas[spacemouse]`` (pyspacemouse), or all of
them as ``mitas[hardware]``.
"""

from .base import DeviceError, HostClock, Robot, RobotState, Sample, Source, Teleop
from .config import RigConfig, load_rig_config
from .loop import RigEpisode, StreamStats, record_rig

__all__ = [
    "DeviceError",
    "HostClock",
    "RigConfig",
    "RigEpisode",
    "Robot",
    "RobotState",
    "Sample",
    "Source",
    "StreamStats",
    "Teleop",
    "load_rig_config",
    "record_rig",
]
