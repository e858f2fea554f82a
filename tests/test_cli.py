"""The `vtt` entry point discovers its subcommands and parses them."""

import pytest

from services import cli


def test_every_command_module_registers_and_help_works(capsys):
    modules = cli.discover()
    parser = cli.build_parser(modules)
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for module in modules:
        assert module.COMMAND[0] in out


def test_unknown_command_fails():
    parser = cli.build_parser(cli.discover())
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["no-such-command"])
    assert exc.value.code != 0
