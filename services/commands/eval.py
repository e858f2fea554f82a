"""`vtt eval`: deterministic evaluation episodes of a checkpoint (its run's config) in a fresh env."""

from __future__ import annotations

import argparse
import json

COMMAND = ("eval",)
HELP = "evaluate a learner checkpoint: deterministic episodes, success rate and return"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="a checkpoint file or a run folder (its checkpoints/latest.pt)")
    p.add_argument("--task", default=None, help="default: the checkpoint's learner task")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=20_000, help="reset seed of the first episode")
    p.add_argument("--json", action="store_true", help="end with a JSON summary line")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from services.learner.checkpoint import load_checkpoint
    from services.learner.evaluation import Evaluator
    from vtt.agent import SlacAgent
    from vtt.config import from_dict

    path = Path(args.checkpoint)
    if path.is_dir() and (path / "checkpoints").is_dir():
        path = path / "checkpoints"
    state = load_checkpoint(path)
    agent_cfg = from_dict(state["config"])
    agent_cfg.device = "cpu"
    task = args.task or state.get("learner", {}).get("task")
    if not task:
        raise SystemExit("the checkpoint names no task; pass --task")
    agent = SlacAgent(agent_cfg)
    agent.load_state_dict(state["agent"])
    ev = Evaluator(task, agent_cfg, episodes=args.episodes, seed=args.seed)
    try:
        result = ev.evaluate(agent.actor_weights())
    finally:
        ev.close()
    result |= {"task": task, "checkpoint": str(path),
               "learner_step": int(state["counters"]["learner_step"]),
               "weights_version": int(state["counters"]["weights_version"])}
    print(f"eval {task}: success {result['success_rate']:.2f} over {args.episodes} episodes, "
          f"mean return {result['mean_return']:.2f}", file=sys.stderr)
    if args.json:
        print(json.dumps(result), flush=True)
    return 0
