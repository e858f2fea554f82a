"""`vtt envs check`: run each task's scripted controller (or uniform random actions, the
baseline a learned policy must beat) and report its success rate."""

from __future__ import annotations

import argparse
import json
import sys
import time

COMMAND = ("envs", "check")
HELP = "run the scripted controllers; print per-task success rate and mean episode length"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=20, help="episodes (seeds 0..N-1)")
    parser.add_argument("--tasks", nargs="+", default=None, help="tasks (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--policy", default="expert", choices=("expert", "random"),
                        help="the scripted controller, or uniform random actions")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def check_task(task: str, episodes: int, first_seed: int = 0, policy: str = "expert") -> dict:
    import numpy as np

    from vtt import envs

    env = envs.make(task)
    wins, lengths, returns = 0, [], []
    try:
        for seed in range(first_seed, first_seed + episodes):
            env.reset(seed=seed)
            rng = np.random.default_rng(seed)
            length, total, done = 0, 0.0, False
            while not done:
                if policy == "expert":
                    action = env.expert_action()
                else:
                    action = rng.uniform(-1.0, 1.0, env.action_space.shape).astype(np.float32)
                _, reward, terminated, truncated, info = env.step(action)
                length += 1
                total += float(reward)
                done = terminated or truncated
            wins += bool(info["success"])
            lengths.append(length)
            returns.append(total)
            print(f"{task} seed {seed}: success={info['success']} length={length}",
                  file=sys.stderr, flush=True)
    finally:
        env.close()
    return {"success_rate": wins / episodes, "mean_length": sum(lengths) / episodes,
            "mean_return": sum(returns) / episodes, "episodes": episodes, "policy": policy}


def run(args: argparse.Namespace) -> int:
    from vtt import envs

    if args.episodes < 1:
        raise SystemExit("--episodes must be >= 1")
    tasks = args.tasks or list(envs.TASKS)
    unknown = [t for t in tasks if t not in envs.TASKS]
    if unknown:
        raise SystemExit(f"unknown task(s) {unknown}; known: {sorted(envs.TASKS)}")
    results = {}
    for task in tasks:
        t0 = time.perf_counter()
        results[task] = check_task(task, args.episodes, args.seed, args.policy)
        results[task]["seconds"] = round(time.perf_counter() - t0, 2)
        if not args.json:
            print(task, results[task])
    if args.json:
        print(json.dumps(results))
    return 0
