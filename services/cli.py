"""The `vtt` console entry point.

Subcommands are discovered, not listed: every module in `services.commands` and `bench`
that defines

    COMMAND = ("group", "name")   # or ("name",) for a top-level command
    HELP = "one line"
    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...

becomes `vtt group name` (or `vtt name`). Command modules keep their module-level imports
light (no torch, pybullet or zenoh at import time) so that `vtt --help` stays fast; heavy
imports go inside `run`.

A command module may also set `OMP_PASSIVE = True`: `main` then sets
`OMP_WAIT_POLICY=PASSIVE` (unless the environment sets it) before the command runs, which is
before torch loads and its OpenMP runtime reads the variable (nothing here imports torch).

A command reports what the user can fix by raising `services.errors.UserError`: one line
`vtt <command>: error: <message>`, exit status 2. `--debug` (before or after the command)
shows its traceback instead.

Run as the process's own command line, the process has `exit_watchdog.EXIT_GRACE_S` to end
once the command has returned (`services.launch.exit_watchdog`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from types import ModuleType

from services.commands import command_file
from services.errors import EXIT_USER_ERROR, UserError
from services.launch import exit_watchdog, lifeline

COMMAND_PACKAGES = ("services.commands", "bench")


def discover() -> list[ModuleType]:
    """Import every command module of COMMAND_PACKAGES, in a stable order."""
    modules = []
    for package_name in COMMAND_PACKAGES:
        package = importlib.import_module(package_name)
        for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
            if info.name.startswith("_"):
                continue
            module = importlib.import_module(f"{package_name}.{info.name}")
            if hasattr(module, "COMMAND"):
                modules.append(module)
    return modules


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors on one line (`vtt local: error: argument --steps: ...`),
    pointing at --help instead of printing the whole usage."""

    def error(self, message: str):
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _debug_flag() -> argparse.ArgumentParser:
    """`--debug`, accepted before and after the command (SUPPRESS: a subcommand's default
    does not overwrite a `vtt --debug` given before it)."""
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the traceback of an error instead of one line")
    return parent


def build_parser(modules: list[ModuleType]) -> argparse.ArgumentParser:
    debug = _debug_flag()
    parser = OneLineParser(
        prog="vtt", description="Visuo-tactile transformers trained with SLAC, as a service.",
        parents=[debug],
    )
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    top.required = True
    groups: dict[str, argparse._SubParsersAction] = {}
    for module in sorted(modules, key=lambda m: m.COMMAND):
        path = tuple(module.COMMAND)
        if len(path) == 1:
            sub = top.add_parser(path[0], help=module.HELP, description=module.HELP,
                                 parents=[debug])
        else:
            group, name = path
            if group not in groups:
                group_parser = top.add_parser(group, help=f"{group} commands")
                groups[group] = group_parser.add_subparsers(dest=f"{group}_command", metavar="NAME")
                groups[group].required = True
            sub = groups[group].add_parser(name, help=module.HELP, description=module.HELP,
                                           parents=[debug])
        module.add_arguments(sub)
        if getattr(module, "TAKES_CONFIG", False):
            sub.add_argument("--config", dest="command_config", default=None,
                             metavar="FILE.toml",
                             help="flags from a TOML file (keys: the flags without dashes; "
                                  "the command line wins), e.g. a run folder's command.toml")
        sub.set_defaults(_run=module.run, _prog=sub.prog, _parser=sub,
                         _omp_passive=bool(getattr(module, "OMP_PASSIVE", False)))
    return parser


def parse(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Parse `argv`; with `--config FILE` the file's flags become the command's defaults and
    the command line is parsed again on top of them."""
    args = parser.parse_args(argv)
    if getattr(args, "command_config", None):
        try:
            defaults = command_file.read_defaults(args.command_config, args._parser)
        except UserError as exc:  # a bad key or value: one line, like argparse's own errors
            parser.exit(EXIT_USER_ERROR, f"{args._prog}: error: {exc}\n")
        sub = args._parser
        saved = ({a.dest: a.default for a in sub._actions if a.dest in defaults},
                 dict(sub._defaults))
        sub.set_defaults(**defaults)
        try:
            args = parser.parse_args(argv)
        finally:  # the parser's own defaults again: a file changes only this parse
            for action in sub._actions:
                if action.dest in saved[0]:
                    action.default = saved[0][action.dest]
            sub._defaults.clear()
            sub._defaults.update(saved[1])
    return args


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # the process's own command line: its teardown may not outlive it
        exit_watchdog.enable()
    lifeline.follow_supervisor()  # a role of `vtt up` stops when the supervisor dies
    parser = build_parser(discover())
    args = parse(parser, argv)
    if args._omp_passive:
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    try:
        code = args._run(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except UserError as exc:
        if getattr(args, "debug", False):
            raise
        print(f"{args._prog}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USER_ERROR
    finally:
        exit_watchdog.arm()  # the command returned: what is left is teardown
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
