"""The simulated tasks (PyBullet) and the real-robot env, behind one gymnasium-style API.

    from vtt import envs
    env = envs.make("pushing", seed=0, substeps=12)
    obs, info = env.reset()

`TASKS` maps each task name to "module:Class"; the module is imported on first use, so
importing `vtt.envs` stays cheap. See `vtt.envs.base` for the shared env and how to add a task.
"""

from __future__ import annotations

import importlib
from typing import Any

TASKS: dict[str, str] = {
    "reach": "vtt.envs.reach:ReachEnv",
    "pushing": "vtt.envs.pushing:PushingEnv",
    "picking": "vtt.envs.picking:PickingEnv",
    "door": "vtt.envs.door:DoorEnv",
    "peg_insertion": "vtt.envs.peg_insertion:PegInsertionEnv",
}

ACTION_DIMS: dict[str, int] = {"reach": 3, "pushing": 3, "picking": 4, "door": 5, "peg_insertion": 3}


def env_class(name: str) -> type:
    """The env class registered under `name` (imports its module)."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; known tasks: {sorted(TASKS)}")
    module_name, class_name = TASKS[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def make(name: str, seed: int | None = None, **overrides: Any):
    """Create task `name`; `seed` seeds the first reset, overrides set its config fields."""
    return env_class(name)(seed=seed, **overrides)


__all__ = ["ACTION_DIMS", "TASKS", "env_class", "make"]
