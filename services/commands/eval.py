"""`vtt eval`: deterministic evaluation episodes of a checkpoint (its run's config) in a fresh env.

A run folder resolves to its best checkpoint (`checkpoints/best.pt`, the best periodic
evaluation) when it has one, else to `latest.pt`; `--which` picks one explicitly. `--random`
adds the uniform random policy on the same episodes. `--eval-workers W` runs the episodes in W
envs in parallel, each in a worker process (1: one env in this process, one episode after
another); the figures depend only on the checkpoint, the episodes and W. `--video DIR` writes the first
`--video-episodes` (default 2) episodes of the policy as `DIR/<task>-ep<k>.mp4`: the agent's
view beside its wrench, success or failure in the title (`vtt.learning.video`).
"""

from __future__ import annotations

import argparse
import json

from services.builder import non_negative_int, positive_int
from services.errors import UserError

COMMAND = ("eval",)
# OpenMP threads sleep at a barrier instead of spinning (services/cli.py sets it before torch
# loads): a spinning team of 2 starves the in-process env (W=1) and the env workers on 2
# cores; measured on reach, 20 episodes under load: 145 s -> 28 s with W=1
OMP_PASSIVE = True
HELP = "evaluate a learner checkpoint: deterministic episodes, success rate and return"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="a checkpoint file, or a run folder (its checkpoints/best.pt "
                                      "when present, else latest.pt; see --which)")
    p.add_argument("--which", choices=("best", "latest"), default=None,
                   help="for a run folder: the best-eval or the latest checkpoint "
                        "(default: best when present)")
    p.add_argument("--task", default=None, help="default: the checkpoint's learner task")
    p.add_argument("--episodes", type=positive_int, default=10)
    p.add_argument("--seed", type=int, default=20_000, help="reset seed of the first episode")
    p.add_argument("--eval-workers", type=positive_int, default=2, metavar="W",
                   help="envs run in parallel, each in a worker process; 1: one env in this "
                        "process (default: 2)")
    p.add_argument("--random", action="store_true",
                   help="also run the uniform random policy on the same episodes")
    p.add_argument("--progress", action="store_true", help="a line on stderr every 10 episodes")
    p.add_argument("--video", default=None, metavar="DIR",
                   help="write the first --video-episodes episodes as mp4 into DIR")
    p.add_argument("--video-episodes", type=non_negative_int, default=2, metavar="K",
                   help="episodes recorded with --video (default 2)")
    p.add_argument("--json", action="store_true", help="end with a JSON summary line")
    from vtt.envs import add_env_set_argument

    add_env_set_argument(p)  # on top of the options the checkpoint's run recorded


def progress_printer(out, every: int = 10):
    """A progress callback for `evaluate_checkpoint`: one line every `every` episodes."""
    def show(label: str, done: int, episodes: int, successes: int) -> None:
        if done % every == 0 or done == episodes:
            print(f"eval {label}: {done}/{episodes} episodes, success {successes / done:.2f}",
                  file=out, flush=True)
    return show


def run(args: argparse.Namespace) -> int:
    import sys

    from services.errors import writable_dir
    from vtt.learning.evaluation import evaluate_checkpoint

    if args.video is not None:
        writable_dir(args.video, "--video")
    try:
        result = evaluate_checkpoint(
            args.checkpoint, which=args.which, task=args.task, episodes=args.episodes,
            seed=args.seed, random=args.random, env_sets=args.env_sets,
            workers=args.eval_workers,
            progress=progress_printer(sys.stderr) if args.progress else None,
            video_dir=args.video, video_episodes=min(args.video_episodes, args.episodes))
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    line = (f"eval {result['task']} ({result['which']} checkpoint {result['checkpoint']}): "
            f"success {result['success_rate']:.2f} over {args.episodes} episodes, "
            f"mean return {result['mean_return']:.2f}")
    if args.random:
        line += (f"; random policy: success {result['random_success_rate']:.2f}, "
                 f"return {result['random_return']:.2f}")
    if result.get("videos"):
        line += f"; videos ({result['video_s']:.1f}s): {', '.join(result['videos'])}"
    print(line, file=sys.stderr)
    if args.json:
        print(json.dumps(result), flush=True)
    return 0
