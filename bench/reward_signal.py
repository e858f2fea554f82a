"""How often a task's reward says anything about the actions: the uniform random policy's
steps at which the reward moved.

    vtt bench reward-signal --tasks door picking --episodes 10 [--env-set curriculum=false] [--json]

A dense reward helps SAC only where it changes with what the policy does. For each task this
steps `episodes` random-policy episodes (reset seeds 0, 1, ...) and reports the fraction of
steps whose reward differs from the step before it by more than `--eps` ("moved"), the
fraction of episodes with at least one such step, the reward's spread within an episode
(the mean over episodes of its standard deviation) and across episodes (the standard
deviation of the episodes' mean rewards), and the success rate. A task whose reward stays
constant within nearly every episode gives the critic a level to fit, not a direction.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

COMMAND = ("bench", "reward-signal")
HELP = "how often the random policy's reward moves, per task (is a dense reward informative?)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from vtt.envs import TASKS, add_env_set_argument

    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=tuple(TASKS))
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--eps", type=float, default=1e-6,
                   help="a reward change smaller than this is no change")
    p.add_argument("--seed", type=int, default=0, help="the first episode's reset seed")
    p.add_argument("--json", action="store_true")
    add_env_set_argument(p)


def measure(task: str, episodes: int, eps: float = 1e-6, seed: int = 0,
            overrides: dict | None = None) -> dict:
    """The random policy's reward figures on `task` (see the module's docstring)."""
    from vtt import envs

    env = envs.make(task, seed=seed, **(overrides or {}))
    moved = steps = moved_episodes = successes = 0
    spreads, means = [], []
    try:
        for k in range(episodes):
            env.reset(seed=seed + k)
            rng = np.random.default_rng(seed + k)
            rewards, success = [], False
            for _ in range(env.max_episode_steps):
                action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
                _obs, reward, terminated, truncated, info = env.step(action)
                rewards.append(float(reward))
                success = success or bool(info.get("success", False))
                if terminated or truncated:
                    break
            r = np.asarray(rewards)
            changes = int((np.abs(np.diff(r)) > eps).sum())
            moved += changes
            steps += max(len(r) - 1, 0)
            moved_episodes += int(changes > 0)
            successes += int(success)
            spreads.append(float(r.std()))
            means.append(float(r.mean()))
    finally:
        env.close()
    return {"task": task, "episodes": episodes, "env_overrides": overrides or {},
            "steps": steps, "moved_fraction": round(moved / max(steps, 1), 4),
            "episodes_with_a_move": round(moved_episodes / episodes, 3),
            "within_episode_std": round(float(np.mean(spreads)), 4),
            "across_episode_std": round(float(np.std(means)), 4),
            "success_rate": round(successes / episodes, 3)}


def run(args: argparse.Namespace) -> int:
    from services.errors import UserError
    from vtt.envs import parse_env_sets

    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    rows = []
    for task in args.tasks:
        try:
            overrides = parse_env_sets(task, args.env_sets)
        except ValueError as exc:
            raise UserError(str(exc)) from exc
        rows.append(measure(task, args.episodes, args.eps, args.seed, overrides))
        r = rows[-1]
        print(f"{task:14s} moved {r['moved_fraction']:.3f} of {r['steps']} steps, in "
              f"{r['episodes_with_a_move']:.2f} of the episodes; reward std within an episode "
              f"{r['within_episode_std']:.3f}, across {r['across_episode_std']:.3f}; success "
              f"{r['success_rate']:.2f}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(rows))
    return 0
