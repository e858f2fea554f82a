"""`vtt envs check`: run each task's scripted controller and report its success rate."""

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
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def check_task(task: str, episodes: int, first_seed: int = 0) -> dict:
    from vtt import envs

    env = envs.make(task)
    wins, lengths = 0, []
    try:
        for seed in range(first_seed, first_seed + episodes):
            env.reset(seed=seed)
            length, done = 0, False
            while not done:
                _, _, terminated, truncated, info = env.step(env.expert_action())
                length += 1
                done = terminated or truncated
            wins += bool(info["success"])
            lengths.append(length)
            print(f"{task} seed {seed}: success={info['success']} length={length}",
                  file=sys.stderr, flush=True)
    finally:
        env.close()
    return {"success_rate": wins / episodes, "mean_length": sum(lengths) / episodes,
            "episodes": episodes}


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
        try:
            results[task] = check_task(task, args.episodes, args.seed)
        except (ImportError, NotImplementedError) as exc:  # a task not yet available
            results[task] = {"error": f"{type(exc).__name__}: {exc}"}
        results[task]["seconds"] = round(time.perf_counter() - t0, 2)
        if not args.json:
            print(task, results[task])
    if args.json:
        print(json.dumps(results))
    return 0 if all("error" not in r for r in results.values()) else 1
