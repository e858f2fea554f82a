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
    reach = local()  # README's first command: reach, its measured overrides, 3,000 steps
    assert reach.task == "reach" and reach.env_steps == 3000
    assert reach.agent_overrides == {"alignment_loss": False, "sac": {"lr": 1e-3},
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
