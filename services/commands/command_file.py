"""`--config FILE.toml`: a command's flags from a file, and the file a run folder keeps.

A command file is flat TOML whose keys are the command's long flags without the dashes
(`num-envs` or `num_envs`; `set` for `--set`, `env-set` for `--env-set`), each with the value
the flag takes: a string, a number, `true`/`false` for a switch, a list for a repeatable flag:

    task = "pushing"
    fusion = "concat"
    minutes = 150
    set = ["sac.batch_size=64"]

Values go through the flag's own type and choices, so a file says exactly what the command
line could. Flags given on the command line win over the file (a repeatable flag's values
add to the file's). `vtt local`, `vtt learner` and `vtt up` write `command.toml` into their run
folder: every flag of the run as parsed, without the run folder and `--resume` themselves,
so `vtt local --config runs/X/command.toml` starts the same run again in a new folder (add
`--run-dir runs/X --resume` to continue that one instead).
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

from services.errors import UserError

NOT_SAVED = {"run_dir", "resume", "resume_if_any", "command_config", "debug", "help"}
FILE_NAME = "command.toml"


def _flags(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """{key: action} for every long option of `parser` (key: the flag without dashes)."""
    out = {}
    for action in parser._actions:
        for option in action.option_strings:
            if option.startswith("--"):
                out[option[2:]] = action
    return out


def _one(action: argparse.Action, value, key: str, where: str):
    if isinstance(value, (dict, list)) or value is None:
        raise UserError(f"{where}: {key} takes one value, got {value!r}")
    text = str(value).lower() if isinstance(value, bool) else str(value)
    try:
        parsed = action.type(text) if action.type else text
    except (argparse.ArgumentTypeError, ValueError, TypeError) as exc:
        raise UserError(f"{where}: {key} = {value!r}: {exc}") from exc
    if action.choices is not None and parsed not in action.choices:
        raise UserError(f"{where}: {key} = {value!r}: choose from "
                        f"{', '.join(map(str, action.choices))}")
    return parsed


def read_defaults(path: str, parser: argparse.ArgumentParser) -> dict:
    """The `dest: value` defaults that `path` sets on `parser`; UserError naming the file
    and the key for anything the command line would refuse."""
    file = Path(path)
    try:
        data = tomllib.loads(file.read_text())
    except OSError as exc:
        raise UserError(f"--config {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"--config {path}: not valid TOML: {exc}") from exc
    flags = _flags(parser)
    known = {k.replace("-", "_"): a for k, a in flags.items()
             if a.dest not in NOT_SAVED or k in ("run-dir", "resume")}
    defaults = {}
    for key, value in data.items():
        action = known.get(key.replace("-", "_"))
        if action is None:
            raise UserError(f"--config {path}: unknown key {key!r}; known: "
                            f"{', '.join(sorted(k.replace('_', '-') for k in known))}")
        if action.nargs == 0:  # a switch: store_true / store_false / --x/--no-x
            if not isinstance(value, bool):
                raise UserError(f"--config {path}: {key} is a switch: true or false, "
                                f"got {value!r}")
            negated = (action.const is False  # store_false
                       or (isinstance(action, argparse.BooleanOptionalAction)
                           and key.replace("_", "-").startswith("no-")))
            defaults[action.dest] = not value if negated else value
        elif isinstance(action, argparse._AppendAction):
            items = value if isinstance(value, list) else [value]
            defaults[action.dest] = [_one(action, v, key, f"--config {path}") for v in items]
        else:
            defaults[action.dest] = _one(action, value, key, f"--config {path}")
    return defaults


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))  # a TOML basic string: JSON's escapes are TOML's


def command_text(args: argparse.Namespace, parser: argparse.ArgumentParser) -> str:
    """The flags of `args` (as parsed by `parser`) as a command file; unset (None) flags,
    the run folder and --resume are left out."""
    lines = [f"# {parser.prog} --config <this file>: the flags this run was started with"]
    for key, action in _flags(parser).items():
        if action.dest in NOT_SAVED or not hasattr(args, action.dest):
            continue
        if key.startswith("no-") and key[3:] in _flags(parser):
            continue  # the --no-x half of a --x/--no-x pair
        value = getattr(args, action.dest)
        if value is None or value == [] or isinstance(value, argparse.Namespace):
            continue
        if action.nargs == 0 and action.const is False:  # store_false: save the flag's sense
            value = not value
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def save(args: argparse.Namespace, folder: str | Path) -> Path | None:
    """Write `command.toml` into `folder` (atomic); nothing for a namespace not from `vtt`."""
    parser = getattr(args, "_parser", None)
    if parser is None:
        return None
    path = Path(folder) / FILE_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{FILE_NAME}.tmp")
    tmp.write_text(command_text(args, parser))
    tmp.replace(path)
    return path
