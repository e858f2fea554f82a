"""`--config FILE.toml`: flags from a file, the command line on top, and the command.toml a
run folder keeps reading back to the same flags (the real `vtt` parser throughout)."""

from __future__ import annotations

import pytest

from services import cli
from services.commands import command_file
from tests.conftest import user_error

PARSER = cli.build_parser(cli.discover())


def _parse(argv):
    return cli.parse(PARSER, argv)


def test_a_file_sets_the_flags_and_the_command_line_wins(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('task = "pushing"\nfusion = "concat"\nminutes = 150\nnum_envs = 3\n'
                    'set = ["sac.batch_size=64"]\nenv-workers = false\njson = true\n')
    args = _parse(["local", "--config", str(path), "--seed", "3", "--fusion", "vtt",
                   "--set", "sac.lr=1e-3"])
    assert (args.task, args.fusion, args.minutes, args.num_envs, args.seed) == (
        "pushing", "vtt", 150.0, 3, 3)
    assert args.overrides == ["sac.batch_size=64", "sac.lr=1e-3"]  # repeatable: both
    assert args.env_workers is False and args.json is True
    negated = tmp_path / "neg.toml"
    negated.write_text("no-env-workers = true\n")
    assert _parse(["local", "--config", str(negated)]).env_workers is False
    unset = _parse(["local"])
    assert unset.task == "reach" and unset.minutes is None  # a file changes only its own parse


@pytest.mark.parametrize("argv", [
    ["local", "--task", "door", "--fusion", "poe", "--minutes", "12.5", "--set", "sac.lr=1e-3",
     "--env-set", "max_episode_steps=40", "--no-env-workers", "--num-envs", "3", "--json"],
    ["learner", "--connect", "tcp/127.0.0.1:7447", "--task", "pushing", "--bf16",
     "--pretrain", "7", "--metrics-port", "-1"],
    ["replay", "--task", "reach", "--no-fsync", "--samples-per-insert", "6.4",
     "--listen", "tcp/127.0.0.1:7000", "--listen", "tcp/127.0.0.1:7001"],
    ["actor", "--actor-id", "a7", "--deterministic", "--random-steps", "50"],
    ["up", "--actors", "3", "--minutes", "2", "--set", "fusion.depth=1"],
])
def test_command_toml_reads_back_to_the_same_flags(argv, tmp_path):
    args = _parse(argv)
    path = command_file.save(args, tmp_path)
    assert path.name == "command.toml"
    again = _parse([argv[0], "--config", str(path)])
    for dest, value in vars(args).items():
        if dest in command_file.NOT_SAVED or dest.startswith("_"):
            continue
        assert getattr(again, dest) == value, (dest, getattr(again, dest), value)


@pytest.mark.parametrize("text, words", [
    ('bogus = 1\n', "unknown key 'bogus'; known: "),
    ('num-envs = "three"\n', "num-envs = 'three': takes int, got 'three'"),
    ('num-envs = 0\n', "num-envs = 0: must be > 0, got 0"),
    ('task = "juggling"\n', "task = 'juggling': choose from reach, pushing"),
    ('json = "yes"\n', "json is a switch: true or false, got 'yes'"),
    ('minutes = [1, 2]\n', "minutes takes one value"),
    ('task = [[[\n', "not valid TOML"),
])
def test_a_bad_file_is_one_line(text, words, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    line = user_error(capsys, ["local", "--config", str(path)])
    assert line.startswith(f"vtt local: error: --config {path}: ") and words in line, line


def test_a_missing_file_is_one_line(tmp_path, capsys):
    line = user_error(capsys, ["learner", "--config", str(tmp_path / "none.toml")])
    assert "No such file or directory" in line
