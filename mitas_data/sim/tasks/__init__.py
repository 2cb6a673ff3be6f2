"""Task registry of the simulated rig: name -> task class (each with a one-line description)."""

from __future__ import annotations

from mitas_data.sim.tasks.base import Task
from mitas_data.sim.tasks.key_insertion import KeyInsertion
from mitas_data.sim.tasks.wiping import Wiping

#: Tasks by name; the first is the default of ``mitas record --rig sim``.
TASKS: dict[str, type[Task]] = {KeyInsertion.name: KeyInsertion, Wiping.name: Wiping}
DEFAULT_TASK = KeyInsertion.name


def task_descriptions() -> dict[str, str]:
    """One line per task, for ``--help``."""
    return {name: cls.description for name, cls in TASKS.items()}


__all__ = ["DEFAULT_TASK", "TASKS", "Task", "task_descriptions"]
