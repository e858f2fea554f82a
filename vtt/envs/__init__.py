"""The simulated tasks (PyBullet) and the real-robot env, behind one gymnasium-style API.

    from vtt import envs
    env = envs.make("pushing", seed=0, move_tolerance=1e-4)
    obs, info = env.reset()

`TASKS` maps each task name to "module:Class"; the module is imported on first use, so
importing `vtt.envs` stays cheap. See `vtt.envs.base` for the shared env and how to add a task.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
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


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _convert(task: str, key: str, raw: str, type_name: str) -> Any:
    """`raw` (a command-line string) as a value of the config field's type `type_name`."""
    t = type_name.replace(" ", "")
    optional = t.endswith("|None") or t.startswith("None|")
    t = t.removesuffix("|None").removeprefix("None|")
    bad = ValueError(f"--env-set {key}={raw}: {task} option {key!r} takes {type_name}")
    if optional and raw.strip().lower() in ("none", "null"):
        return None
    scalar = {"float": float, "int": int, "str": str}
    try:
        if t == "bool":
            low = raw.strip().lower()
            if low not in _TRUE + _FALSE:
                raise bad
            return low in _TRUE
        if t in scalar:
            return scalar[t](raw)
        if t.startswith("tuple["):
            inner = t[len("tuple["):-1].split(",")
            parts = [x for x in raw.strip().strip("()[]").split(",") if x.strip()]
            if inner[-1] == "...":
                inner = inner[:1] * len(parts)
            if len(parts) != len(inner):
                raise bad
            return tuple(scalar[e](x) for e, x in zip(inner, parts, strict=True))
        if t.startswith("dict"):
            value = json.loads(raw)
            if not isinstance(value, dict):
                raise bad
            return value
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        raise bad from exc
    raise bad


def parse_env_sets(task: str, items: list[str] | None) -> dict[str, Any]:
    """`--env-set KEY=VALUE` strings as `make()` overrides for `task`, each value converted to
    its config field's type; ValueError (one line, naming the known keys) on a bad item."""
    cls = env_class(task).config_cls
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--env-set expects KEY=VALUE, got {item!r}")
        if key not in fields:
            raise ValueError(f"--env-set: unknown {task} option {key!r}; known: "
                             f"{', '.join(sorted(fields))}")
        out[key] = _convert(task, key, raw, str(fields[key].type))
    return out


def format_env_sets(overrides: dict[str, Any]) -> list[str]:
    """`make()` overrides as the `--env-set KEY=VALUE` strings `parse_env_sets` reads back."""
    def text(value: Any) -> str:
        if value is None:
            return "none"
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, (tuple, list)):
            return ",".join(repr(v) for v in value)
        if isinstance(value, dict):
            return json.dumps(value)
        return repr(value) if isinstance(value, float) else str(value)

    return [f"{key}={text(value)}" for key, value in overrides.items()]


def add_env_set_argument(parser) -> None:
    """The `--env-set KEY=VALUE` option (repeatable) of every command that makes sim envs."""
    parser.add_argument("--env-set", dest="env_sets", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="sim env option, e.g. move_tolerance=0.001 or "
                             "workspace_low=0.1,-0.2,0.025 (repeatable; a field of the task's "
                             "config, see docs/ENVS.md)")


__all__ = ["ACTION_DIMS", "TASKS", "add_env_set_argument", "env_class", "format_env_sets", "make",
           "parse_env_sets"]
