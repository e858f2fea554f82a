"""`vtt bench env`: single-process env throughput with random actions, resets included.

Render (getCameraImage) and physics (IK + the physics steps until the hand reaches the
action's target + sensor reads) are timed separately with perf_counter; steps_per_s counts everything (actions, contacts, info, resets) in wall
time; cpu_steps_per_s divides by the process's CPU time instead, which a loaded machine
disturbs less.
"""

from __future__ import annotations

import argparse
import json
import time

from services.errors import UserError

COMMAND = ("bench", "env")
HELP = "env steps/s with random actions (render and physics timed separately)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", default="pushing")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-substeps", type=int, default=None,
                        help="override the cap on physics steps per action")
    parser.add_argument("--move-tolerance", type=float, default=None,
                        help="override the distance (m) at which an action's move is done")
    parser.add_argument("--renderer", choices=("tiny", "egl"), default="tiny")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def bench(task: str, steps: int, seed: int = 0, **overrides) -> dict:
    import numpy as np

    from vtt import envs

    env = envs.make(task, seed=seed, **overrides)
    rng = np.random.default_rng(seed)
    render = physics = 0.0
    resets = substeps = 0
    try:
        env.reset()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            _, _, terminated, truncated, _ = env.step(a)
            render += env.render_time
            physics += env.physics_time
            substeps += env.last_substeps
            if terminated or truncated:
                env.reset()
                resets += 1
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
    finally:
        env.close()
    return {
        "task": task,
        "steps_per_s": round(steps / wall, 1),
        "cpu_steps_per_s": round(steps / max(cpu, 1e-9), 1),  # per CPU-second: load-robust
        "render_ms": round(1e3 * render / steps, 3),
        "physics_ms": round(1e3 * physics / steps, 3),
        "other_ms": round(1e3 * (wall - render - physics) / steps, 3),
        "steps": steps,
        "resets": resets,
        "mean_substeps": round(substeps / steps, 1),  # physics steps per action
        "max_substeps": env.cfg.max_substeps,
        "move_tolerance": env.cfg.move_tolerance,
        "renderer": env.cfg.renderer,
    }


def run(args: argparse.Namespace) -> int:
    if args.steps < 1:
        raise UserError("--steps must be >= 1")
    overrides = {"renderer": args.renderer}
    if args.max_substeps is not None:
        overrides["max_substeps"] = args.max_substeps
    if args.move_tolerance is not None:
        overrides["move_tolerance"] = args.move_tolerance
    result = bench(args.task, args.steps, args.seed, **overrides)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k}: {v}")
    return 0
