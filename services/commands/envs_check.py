"""`vtt envs check`: run each task's scripted controller (or uniform random actions, the
baseline a learned policy must beat) and report per task its success rate, mean return,
mean episode length and contact rate (the fraction of episodes in which the hand touched
the task's object at some step: `info["object_contact"]`)."""

from __future__ import annotations

import argparse
import json
import sys
import time

from services.errors import UserError

COMMAND = ("envs", "check")
HELP = "run the scripted controllers (or random actions); per task success, return, contact rate"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=20, help="episodes (seeds 0..N-1)")
    parser.add_argument("--tasks", nargs="+", default=None, help="tasks (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--policy", default="expert", choices=("expert", "random"),
                        help="the scripted controller, or uniform random actions")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    from vtt.envs import add_env_set_argument

    add_env_set_argument(parser)


def check_task(task: str, episodes: int, first_seed: int = 0, policy: str = "expert",
               overrides: dict | None = None) -> dict:
    import numpy as np

    from vtt import envs

    env = envs.make(task, **(overrides or {}))
    wins, touched, lengths, returns = 0, 0, [], []
    try:
        for seed in range(first_seed, first_seed + episodes):
            env.reset(seed=seed)
            rng = np.random.default_rng(seed)
            length, total, done, contact = 0, 0.0, False, False
            while not done:
                if policy == "expert":
                    action = env.expert_action()
                else:
                    action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
                _, reward, terminated, truncated, info = env.step(action)
                length += 1
                total += float(reward)
                contact = contact or bool(info.get("object_contact", info["contact"]))
                done = terminated or truncated
            wins += bool(info["success"])
            touched += contact
            lengths.append(length)
            returns.append(total)
            print(f"{task} seed {seed}: success={info['success']} length={length} "
                  f"return={total:.2f} contact={contact}",
                  file=sys.stderr, flush=True)
    finally:
        env.close()
    return {"success_rate": wins / episodes, "contact_rate": touched / episodes,
            "mean_return": sum(returns) / episodes, "mean_length": sum(lengths) / episodes,
            "episodes": episodes, "policy": policy, "env_overrides": dict(overrides or {})}


def run(args: argparse.Namespace) -> int:
    from vtt import envs

    if args.episodes < 1:
        raise UserError("--episodes must be >= 1")
    tasks = args.tasks or list(envs.TASKS)
    unknown = [t for t in tasks if t not in envs.TASKS]
    if unknown:
        raise UserError(f"unknown task(s) {unknown}; known: {sorted(envs.TASKS)}")
    try:
        overrides = {task: envs.parse_env_sets(task, args.env_sets) for task in tasks}
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    results = {}
    for task in tasks:
        t0 = time.perf_counter()
        try:
            results[task] = check_task(task, args.episodes, args.seed, args.policy,
                                       overrides[task])
        except ValueError as exc:  # a value the env rejects (e.g. a low > high box)
            raise UserError(f"{task}: {exc}") from exc
        results[task]["seconds"] = round(time.perf_counter() - t0, 2)
        if not args.json:
            print(task, results[task])
    if args.json:
        print(json.dumps(results))
    return 0
