"""The `vtt` entry point discovers its subcommands and parses them."""

import os
import subprocess
import sys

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


# Runs `vtt <argv>` in a fresh interpreter that records OMP_WAIT_POLICY at the moment torch is
# first imported: OpenMP reads it when torch loads, so a later setting does nothing.
_OMP_PROBE = r"""
import importlib.abc, os, sys
seen = []
class Watch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "torch" and not seen:
            seen.append(os.environ.get("OMP_WAIT_POLICY", "unset"))
        return None
sys.meta_path.insert(0, Watch())
from services.cli import main
code = main(sys.argv[1:])
print("exit", code, "omp at torch import", seen[0] if seen else "no torch")
"""


@pytest.mark.parametrize("command", ["local", "eval"])
def test_omp_passive_commands_set_it_before_torch_loads(command, tmp_path):
    not_a_folder = tmp_path / "a-file"
    not_a_folder.write_text("")
    argv = {"local": ["local", "--steps", "100", "--run-dir", str(not_a_folder),
                      "--metrics-port", "-1"],
            "eval": ["eval", str(tmp_path / "missing.pt")]}[command]
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", _OMP_PROBE, *argv], env=env,
                         capture_output=True, text=True, timeout=120)
    assert "exit 2 omp at torch import PASSIVE" in out.stdout, out.stdout + out.stderr


def test_command_modules_load_without_torch():
    probe = ("import sys; from services import cli; cli.build_parser(cli.discover()); "
             "print(sorted(m for m in ('torch', 'zenoh', 'pybullet') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_readme_lists_every_bench():
    """README's `vtt bench a|b|... --help` line names every bench there is."""
    from pathlib import Path

    readme = (Path(cli.__file__).resolve().parents[1] / "README.md").read_text()
    line = next(ln for ln in readme.splitlines() if ln.startswith("vtt bench "))
    listed = set(line.split()[2].split("|"))
    benches = {m.COMMAND[1] for m in cli.discover() if m.COMMAND[0] == "bench"}
    assert benches == listed
