"""`vtt local`'s named recipes: every budget takes the learning recipe unless told
otherwise (`--recipe smoke` is the quick check), and a flag given beats the recipe."""

from __future__ import annotations

from services import cli
from services.commands.local import config

PARSER = cli.build_parser(cli.discover())


def local(*argv: str):
    return config(cli.parse(PARSER, ["local", *argv]))


def test_a_step_budget_takes_the_learning_recipe_like_a_timed_one():
    door = local("--task", "door", "--steps", "10000")
    timed = local("--task", "door", "--minutes", "30")
    for cfg in (door, timed):
        assert (cfg.updates_per_step, cfg.min_env_steps, cfg.pretrain_updates,
                cfg.eval_every_steps, cfg.eval_episodes, cfg.final_eval_episodes) \
            == (0.5, 1000, 300, 1000, 20, 100)
    assert door.env_steps == 10000 and door.agent_overrides == {}
    reach = local()  # README's first command: reach, its measured overrides, 5,000 steps
    assert reach.task == "reach" and reach.env_steps == 5000
    assert reach.agent_overrides == {"alignment_loss": False,
                                     "sac": {"lr": 1e-3, "batch_size": 32},
                                     "latent": {"batch_size": 16}}


def test_the_smoke_recipe_and_given_flags():
    smoke = local("--recipe", "smoke", "--steps", "4000")
    assert (smoke.updates_per_step, smoke.min_env_steps, smoke.pretrain_updates,
            smoke.eval_every_steps, smoke.eval_episodes, smoke.final_eval_episodes) \
        == (0.05, 500, 50, 1000, 5, 0)
    given = local("--steps", "2000", "--updates-per-step", "0.25", "--final-eval-episodes", "0",
                  "--set", "sac.lr=3e-4")
    assert given.updates_per_step == 0.25 and given.final_eval_episodes == 0
    assert given.min_env_steps == 1000 and given.agent_overrides["sac"]["lr"] == 3e-4


def test_the_recipe_names_and_the_default_budget_are_the_run_configs():
    from services.commands import local as command
    from services.run_spec import DEFAULT_STEPS, LOCAL_PRESETS

    assert tuple(LOCAL_PRESETS) == command.RECIPES
    assert command.DEFAULT_STEPS == DEFAULT_STEPS


def _role_configs(cfg, folder):
    from services.builder import agent_config
    from services.run_spec import RunSpec

    agent = agent_config(cfg.preset, cfg.fusion, cfg.task, device=cfg.device, seed=cfg.seed,
                         overrides=cfg.agent_overrides)
    spec = RunSpec.local(cfg, agent, folder)
    return spec.agent, spec.replay, spec.learner, spec.actors, spec.minutes


def test_a_preset_from_python_is_the_command_lines_run(tmp_path):
    """`run_local(LocalConfig.named("reach-30min"))` trains what `vtt local --task reach
    --minutes 30` does: the same LocalConfig, so the same agent and role configs; likewise
    the smoke preset and `--recipe smoke`, and the plain recipe and `vtt local --task door`."""
    from services.run_spec import UNLIMITED_STEPS, LocalConfig

    pairs = [(LocalConfig.named("reach-30min"), local("--task", "reach", "--minutes", "30")),
             (LocalConfig.named("smoke", env_steps=800), local("--recipe", "smoke",
                                                                "--steps", "800")),
             (LocalConfig.named("learn", task="door", seed=2),
              local("--task", "door", "--seed", "2"))]
    for from_python, from_cli in pairs:
        assert from_python == from_cli
        assert _role_configs(from_python, tmp_path) == _role_configs(from_cli, tmp_path)
    timed = pairs[0][0]
    assert timed.minutes == 30 and timed.env_steps == UNLIMITED_STEPS
    assert timed.agent_overrides["sac"] == {"lr": 1e-3, "batch_size": 32}  # reach's measured
    assert pairs[1][0].updates_per_step == 0.05 and pairs[1][0].final_eval_episodes == 0


def test_a_plain_local_config_paces_as_the_recipe_and_a_given_override_wins():
    from services.run_spec import LEARN_RECIPE, LocalConfig

    plain = LocalConfig()
    assert (plain.updates_per_step, plain.min_env_steps, plain.pretrain_updates,
            plain.eval_every_steps, plain.eval_episodes, plain.final_eval_episodes) == tuple(
        LEARN_RECIPE[k] for k in ("updates_per_step", "min_steps", "pretrain", "eval_every",
                                  "eval_episodes", "final_eval_episodes"))
    mine = LocalConfig.named("learn", agent_overrides={"sac": {"lr": 5e-4, "batch_size": 8}})
    assert mine.agent_overrides == {"alignment_loss": False, "latent": {"batch_size": 16},
                                    "sac": {"lr": 5e-4, "batch_size": 8}}
    import pytest

    with pytest.raises(ValueError, match="unknown local preset 'fast'"):
        LocalConfig.named("fast")


def test_the_threads_default_leaves_a_2_core_hosts_second_core_to_the_envs(monkeypatch):
    from services import run_spec

    for cores, threads in ((1, 1), (2, 1), (3, 2), (16, 2)):
        monkeypatch.setattr(run_spec.os, "sched_getaffinity", lambda pid, n=cores: set(range(n)))
        assert run_spec.local_threads() == threads
        assert local().threads == threads
        assert run_spec.LocalConfig().threads == threads
    assert local("--threads", "3").threads == 3
