"""The real-robot env wired to Zenoh: `make_robot_env` for the actor, and the fake robot.

    from services.robot import make_robot_env
    env = make_robot_env("deploy/robot/franka_pushing.json")        # opens its own session
    env = make_robot_env(cfg_dict_or_RobotConfig, session=session)  # or shares one

A robot config file is the JSON form of `vtt.envs.robot.RobotConfig`, plus an optional
`"zenoh"` section with the fields of `services.transport.ZenohConfig` (mode, listen,
connect, scouting, config_file) used when no session is passed.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vtt.envs.robot import RobotConfig, RobotEnv


def load_robot_config(config: str | Path | dict | RobotConfig) -> tuple[RobotConfig, dict]:
    """(RobotConfig, zenoh section dict) from a JSON path, a dict or a RobotConfig."""
    if isinstance(config, RobotConfig):
        return config, {}
    if isinstance(config, str | Path):
        path = Path(config)
        if not path.is_file():
            raise ValueError(f"robot config file {str(path)!r} does not exist")
        config = json.loads(path.read_text())
    if not isinstance(config, dict):
        raise ValueError(f"robot config must be a path, a dict or a RobotConfig, got {type(config)}")
    data = dict(config)
    zenoh_section = data.pop("zenoh", {}) or {}
    return RobotConfig.from_dict(data), zenoh_section


def make_robot_env(config: str | Path | dict | RobotConfig, session: Any = None,
                   operator_prompt: Callable[[str], str] = input) -> RobotEnv:
    """A `RobotEnv` talking to the robot over Zenoh (a session of its own unless given one)."""
    from services.robot.link import ZenohRobotLink
    from services.transport import ZenohConfig, open_session

    cfg, zenoh_section = load_robot_config(config)
    own = session is None
    if own:
        try:
            zcfg = ZenohConfig(**zenoh_section)
        except TypeError as exc:
            raise ValueError(f"bad 'zenoh' section in robot config: {exc}") from exc
        session = open_session(zcfg)
    link = ZenohRobotLink(session, cfg.namespace, own_session=own)
    return RobotEnv(link, cfg, operator_prompt=operator_prompt)


__all__ = ["load_robot_config", "make_robot_env"]
