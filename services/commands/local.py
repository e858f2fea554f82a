"""`vtt local`: replay, learner and actor envs in one process (one in-process Zenoh session).

The budget is `--steps N` env steps (default 3000) or `--minutes M` of wall clock (from the
start, collection and pre-training included). Either way the flags left unset take a named
recipe, `--recipe learn` by default: the measured learning recipe of docs/RESULTS.md
("Learning evidence"), which ends by evaluating the best checkpoint over
`--final-eval-episodes` (default 100) held-out episodes beside the random policy and prints
one JSON line on stdout with final_eval_success, random_success, final_eval_return,
random_return, env_steps, updates and best_checkpoint (also in the run folder's
final_eval.json and summary.json). So `vtt local --task reach --minutes 30` and
`vtt local --task door --steps 10000` alone train what docs/RESULTS.md reports.
`--recipe smoke` is the quick check that every part runs (a twentieth of the updates, short
evaluations, no held-out evaluation): it does not learn.
"""

from __future__ import annotations

import argparse
import json

from services.builder import (
    add_watch_arguments,
    bounded,
    metrics_port,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)
from services.errors import UserError
from vtt.config import PRESETS

TAKES_CONFIG = True  # --config FILE.toml (services/commands/command_file.py)
COMMAND = ("local",)
UNLIMITED_STEPS = 10**9  # --minutes without --steps: the clock is the budget
DEFAULT_STEPS = 3000  # neither --steps nor --minutes: reach learns in ~15 min on 2 cores
# --recipe learn (the default): the flags left unset take services.run_spec.LEARN_RECIPE
RECIPES = ("learn", "smoke")
# OpenMP threads sleep at a barrier instead of spinning (services/cli.py sets it before torch
# loads): the learner's team shares the cores with the actor and the env workers
OMP_PASSIVE = True
HELP = "train in one process: replay + learner + actor envs on an in-process Zenoh session"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="reach",
                   choices=("reach", "pushing", "picking", "door", "peg_insertion"))
    p.add_argument("--fusion", default="vtt", choices=("vtt", "concat", "poe", "mult"))
    p.add_argument("--preset", default="cpu", choices=tuple(PRESETS))
    p.add_argument("--recipe", default="learn", choices=RECIPES,
                   help="the defaults of the flags left unset: learn (the measured learning "
                        "recipe, ending with the held-out evaluation) or smoke (every part "
                        "runs, nothing learns)")
    p.add_argument("--steps", type=bounded(int, 100, strict=False), default=None,
                   help=f"env-step budget (default {DEFAULT_STEPS}; with --minutes: none)")
    p.add_argument("--minutes", type=positive_float, default=None,
                   help="wall-clock budget in minutes from the start; then the final evaluation "
                        "and one JSON line on stdout")
    p.add_argument("--final-eval-episodes", type=non_negative_int, default=None,
                   help="held-out episodes for the best checkpoint and the random policy at the "
                        "end (default: 100; --recipe smoke: none)")
    p.add_argument("--final-eval-seed", type=int, default=None,
                   help="reset seed of the final evaluation's first episode (default 1000000; "
                        "must not overlap the periodic evaluation's 10000+seed...)")
    p.add_argument("--num-envs", type=positive_int, default=2, help="envs in the actor")
    p.add_argument("--env-workers", action=argparse.BooleanOptionalAction, default=True,
                   help="step each actor env in a worker process (default; PyBullet holds the "
                        "GIL, so envs stepped in this process stall the learner's thread)")
    p.add_argument("--min-steps", type=non_negative_int, default=None,
                   help="random initial collection before updates (default 1000; --recipe "
                        "smoke: min(500, steps/4))")
    p.add_argument("--pretrain", type=non_negative_int, default=None,
                   help="model pre-training updates (default 300; --recipe smoke: "
                        "min(50, steps/40))")
    p.add_argument("--updates-per-step", type=non_negative_float, default=None,
                   help="SLAC iterations per env step, held by the replay's rate limiter "
                        "(default 0.5; --recipe smoke: 0.05)")
    p.add_argument("--eval-every", type=non_negative_int, default=None,
                   help="env steps between evaluations (default 1000; --recipe smoke: "
                        "steps/4; 0: none)")
    p.add_argument("--eval-episodes", type=non_negative_int, default=None,
                   help="episodes per periodic evaluation (default 20; --recipe smoke: 5)")
    p.add_argument("--eval-workers", type=positive_int, default=2,
                   help="envs (worker processes) the periodic and final evaluations step in "
                        "parallel (1: one in-process env)")
    p.add_argument("--max-updates", type=non_negative_int, default=None,
                   help="stop after this many iterations")
    p.add_argument("--checkpoint-every", type=positive_int, default=100,
                   help="SLAC iterations between checkpoints (and at the end); a killed run "
                        "resumes from the last one")
    p.add_argument("--run-dir", default=None, help="default: runs/<task>-<fusion>-<timestamp>")
    p.add_argument("--runs", default="runs", help="folder for new run folders")
    p.add_argument("--resume", action="store_true",
                   help="continue --run-dir (or the newest runs/<task>-<fusion>-*): the learner from "
                        "its latest checkpoint, the replay from its saved chunks; give the run's "
                        "own flags (only the budget and the process's resources may change)")
    p.add_argument("--metrics-port", type=metrics_port, default=None,
                   help="Prometheus /metrics port (default 9100, or the next free one above it; "
                        "0: any free; -1: none)")
    p.add_argument("--threads", type=positive_int, default=2,
                   help="torch intra-op threads of the process (1 where other work shares "
                        "the cores: docs/RESULTS.md \"Local run\")")
    p.add_argument("--device", default="cpu", help="learner device: cpu, cuda, auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--progress-every", type=non_negative_float, default=5.0,
                   help="seconds between progress lines")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="agent config override, e.g. sac.batch_size=16 (repeatable)")
    p.add_argument("--json", action="store_true", help="end with a JSON summary line on stdout")
    add_watch_arguments(p)
    p.add_argument("--demos", default=None, metavar="DIR",
                   help="a demonstration set (vtt demos record) or a LeRobot dataset "
                        "(meta/info.json) in a replay table of its own")
    p.add_argument("--demo-ratio", type=non_negative_float, default=0.5,
                   help="fraction of every model and SAC batch drawn from --demos (RLPD: 0.5)")
    from vtt.envs import add_env_set_argument

    add_env_set_argument(p)


def check_demos(folder: str, task: str) -> None:
    """Refuse (one line) a demonstration set that is unfinished or of another task."""
    from proto.limits import DEFAULT_LIMITS
    from services.data.demos import DemoError, check_fits, read_manifest
    from vtt.envs import ACTION_DIMS

    try:
        check_fits(read_manifest(folder), folder, task, ACTION_DIMS[task], DEFAULT_LIMITS.image_shape)
    except DemoError as exc:
        raise UserError(str(exc)) from exc


def config(args: argparse.Namespace):
    """The LocalConfig these arguments describe: the flags left unset take `--recipe`'s
    values (`args` is left as given: the run folder's command.toml holds the recipe's name,
    and a resume derives the same values again)."""
    from services.builder import parse_overrides
    from services.run_spec import LEARN_RECIPE, LEARN_TASK_OVERRIDES, LocalConfig
    from vtt.envs import parse_env_sets

    timed = args.minutes is not None
    steps = args.steps if args.steps is not None else (UNLIMITED_STEPS if timed
                                                       else DEFAULT_STEPS)
    recipe = (dict(LEARN_RECIPE) if args.recipe == "learn" else {
        "updates_per_step": 0.05, "min_steps": min(500, steps // 4),
        "pretrain": min(50, steps // 40), "eval_every": max(1, steps // 4) if not timed
        else 1000, "eval_episodes": 5, "final_eval_episodes": 0})
    v = {name: value if getattr(args, name) is None else getattr(args, name)
         for name, value in recipe.items()}
    overrides = list(args.overrides)
    if args.recipe == "learn":
        overrides = [o for o in LEARN_TASK_OVERRIDES.get(args.task, [])
                     if o not in overrides] + overrides
    extra = {} if args.final_eval_seed is None else {"final_eval_seed": args.final_eval_seed}
    try:
        cfg = LocalConfig(
            task=args.task, fusion=args.fusion, preset=args.preset, env_steps=steps,
            num_envs=args.num_envs, env_workers=args.env_workers,
            min_env_steps=v["min_steps"], pretrain_updates=v["pretrain"],
            updates_per_step=v["updates_per_step"], eval_every_steps=v["eval_every"],
            eval_episodes=v["eval_episodes"], eval_workers=args.eval_workers,
            max_updates=args.max_updates, checkpoint_every=args.checkpoint_every,
            run_dir=args.run_dir, run_root=args.runs, resume=args.resume,
            metrics_port=args.metrics_port,
            threads=args.threads, device=args.device, seed=args.seed,
            progress_every_s=args.progress_every, agent_overrides=parse_overrides(overrides),
            minutes=args.minutes, final_eval_episodes=v["final_eval_episodes"],
            env_overrides=parse_env_sets(args.task, args.env_sets),
            demos=args.demos, demo_ratio=args.demo_ratio,
            tensorboard=args.tensorboard == "on", video_episodes=args.video_episodes, **extra,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    return cfg


def run(args: argparse.Namespace) -> int:
    import logging
    import sys

    from services.builder import install_stop_signals
    from services.commands import command_file
    from services.local.run import run_local

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    cfg = config(args)
    if cfg.demos:
        check_demos(cfg.demos, cfg.task)
    stop = install_stop_signals()
    # a RunFolderError is a UserError: one line
    summary = run_local(cfg, stop, on_folder=lambda folder: command_file.save(args, folder))
    final = "final_eval" in summary
    print(f"done in {summary['wall_s']:.0f}s: env_steps={summary['env_steps']} "
          f"updates={summary['updates']} "
          f"{'held-out' if final else 'last'} eval success={summary['final_eval_success']}"
          + (f" (random {summary['random_success']})" if final else "") + "\n"
          f"outputs in {summary['run_dir']}: config.json, checkpoints/latest.pt and best.pt, "
          f"eval.csv, eval.png, baseline.json, summary.json"
          + (", final_eval.json" if final else ""), file=sys.stderr, flush=True)
    if args.json or args.minutes is not None:
        print(json.dumps(summary), flush=True)
    return 0
