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

from mitas_data.sim.config import SIM_EPOCH_NS, SimConfig
from mitas_data.sim.env import STREAM_NAMES, SimEnv, StepResult, make_env
from mitas_data.sim.record import RecordResult, episode_seed, record_sim, record_sim_episode
from mitas_data.sim.tasks import DEFAULT_TASK, TASKS, task_descriptions

__all__ = [
    "DEFAULT_TASK",
    "SIM_EPOCH_NS",
    "STREAM_NAMES",
    "TASKS",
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
