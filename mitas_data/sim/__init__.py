"""The simulated rig: a 4-DoF end effector holding an object in a parallel gripper with a GelSight
Mini on one finger, an Evetac on the other and a wrist camera; tasks where each sensor carries what
the others cannot (see ``docs/sim`` and the design note SIM.md).

    from mitas_data.sim import make_env
    env = make_env("key_insertion", seed=0)
    env.reset()
    while True:
        r = env.step(env.expert_action())
        if r.done:
            break
"""

from typing import TYPE_CHECKING, Any

from mitas_data.sim.config import SIM_EPOCH_NS, SimConfig
from mitas_data.sim.tasks import DEFAULT_TASK, TASKS, task_descriptions

if TYPE_CHECKING:
    from mitas_data.sim.env import STREAM_NAMES, SimEnv, StepResult, make_env
    from mitas_data.sim.record import (
        DemoNoise,
        ExpertLabels,
        RecordResult,
        episode_seed,
        record_sim,
        record_sim_episode,
    )

# The renderers pull in trimesh, scipy and networkx (~0.7 s): load them on first use, so that
# listing the tasks (``mitas record --help``) stays fast.
_LAZY = {
    "STREAM_NAMES": "env",
    "SimEnv": "env",
    "StepResult": "env",
    "make_env": "env",
    "DemoNoise": "record",
    "ExpertLabels": "record",
    "RecordResult": "record",
    "episode_seed": "record",
    "record_sim": "record",
    "record_sim_episode": "record",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"mitas_data.sim.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'mitas_data.sim' has no attribute {name!r}")


__all__ = [
    "DEFAULT_TASK",
    "SIM_EPOCH_NS",
    "STREAM_NAMES",
    "TASKS",
    "DemoNoise",
    "ExpertLabels",
    "RecordResult",
    "SimConfig",
    "SimEnv",
    "StepResult",
    "episode_seed",
    "make_env",
    "record_sim",
    "record_sim_episode",
    "task_descriptions",
]
