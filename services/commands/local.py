"""`vtt local`: replay, learner and actor envs in one process (one in-process Zenoh session).

The budget is `--steps N` env steps (default 5000) or `--minutes M` of wall clock (from the
start, collection and pre-training included). Either way the flags left unset take a named
recipe, `--recipe learn` by default: the measured learning recipe of docs/RESULTS.md
("Learning evidence"), which ends by evaluating the best checkpoint over
`--final-eval-episodes` (default 100) held-out episodes beside the random policy and prints
one JSON line on stdout with final_eval_success, random_success, final_eval_return,
random_return, env_steps, updates and best_checkpoint (also in the run folder's
final_eval.json and summary.json). So `vtt local --task reach --minutes 30` and
`vtt local --task door --steps 10000` alone train what docs/RESULTS.md reports.
`--recipe smoke` is the quick check that every part runs (a twentieth of the updates, short
evaluations, no held-out evaluation): it does not learn. The recipes are
`services.run_spec.LocalConfig.named`'s: from Python, `run_local(LocalConfig.named(
"reach-30min"))` is the run `vtt local --task reach --minutes 30` makes.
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
# the flags left unset take a named preset's values (services.run_spec.LOCAL_PRESETS;
# --recipe learn, the default, is LEARN_RECIPE)
RECIPES = ("learn", "reach-30min", "smoke")  # = LOCAL_PRESETS (a test checks; no configs load
DEFAULT_STEPS = 5000  # here): services.run_spec.DEFAULT_STEPS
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
                        "recipe, ending with the held-out evaluation), reach-30min (that, on "
                        "reach, for 30 minutes) or smoke (every part runs, nothing learns)")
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
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch intra-op threads of the process (default: 1 on a host of 2 "
                        "cores or fewer, else 2)")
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
    """The LocalConfig these arguments describe: `LocalConfig.named(--recipe)` with the
    flags given on top (`args` is left as given: the run folder's command.toml holds the
    recipe's name, and a resume derives the same values again)."""
    from services.builder import parse_overrides
    from services.run_spec import UNLIMITED_STEPS, LocalConfig
    from vtt.envs import parse_env_sets

    given = {"env_steps": args.steps, "min_env_steps": args.min_steps,
             "pretrain_updates": args.pretrain, "updates_per_step": args.updates_per_step,
             "eval_every_steps": args.eval_every, "eval_episodes": args.eval_episodes,
             "final_eval_episodes": args.final_eval_episodes,
             "final_eval_seed": args.final_eval_seed, "minutes": args.minutes,
             "threads": args.threads}
    knobs = {k: v for k, v in given.items() if v is not None}
    if args.minutes is not None and args.steps is None:
        knobs["env_steps"] = UNLIMITED_STEPS
    try:
        return LocalConfig.named(
            args.recipe, **knobs, task=args.task, fusion=args.fusion, preset=args.preset,
            num_envs=args.num_envs, env_workers=args.env_workers,
            eval_workers=args.eval_workers, max_updates=args.max_updates,
            checkpoint_every=args.checkpoint_every, run_dir=args.run_dir, run_root=args.runs,
            resume=args.resume, metrics_port=args.metrics_port, device=args.device, seed=args.seed, progress_every_s=args.progress_every,
            agent_overrides=parse_overrides(args.overrides),
            env_overrides=parse_env_sets(args.task, args.env_sets),
            demos=args.demos, demo_ratio=args.demo_ratio,
            tensorboard=args.tensorboard == "on", video_episodes=args.video_episodes)
    except ValueError as exc:
        raise UserError(str(exc)) from exc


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
