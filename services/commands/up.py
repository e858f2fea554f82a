"""`vtt up`: router, replay, learner and K actor processes on this host (services/launch/up.py)."""

from __future__ import annotations

import argparse

from services.builder import (
    add_agent_arguments,
    add_watch_arguments,
    identifier,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)
from services.run_spec import UpConfig

UP = UpConfig()  # the flags' defaults: the learning recipe's (services/run_spec.py)

TAKES_CONFIG = True  # --config FILE.toml (services/commands/command_file.py)
COMMAND = ("up",)
HELP = ("start a router, a replay, a learner and K actors as processes on this host; one "
        "progress line, crashed actors restarted, a clean stop")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="reach",
                   choices=("reach", "pushing", "picking", "door", "peg_insertion"))
    add_agent_arguments(p)
    add_watch_arguments(p)  # the learner's
    p.add_argument("--actors", type=positive_int, default=2, help="actor processes")
    p.add_argument("--num-envs", type=positive_int, default=1, help="envs per actor")
    p.add_argument("--minutes", type=positive_float, default=None,
                   help="stop after this many minutes (default: on Ctrl-C / SIGTERM)")
    p.add_argument("--run", type=identifier, default="up", help="the run id on the wire")
    p.add_argument("--run-dir", default=None,
                   help="default: runs/up-<task>-<fusion>-<timestamp> (under --runs)")
    p.add_argument("--runs", default="runs", help="folder for new run folders")
    p.add_argument("--resume", action="store_true",
                   help="continue the stopped run in --run-dir: the replay's data, the "
                        "learner's checkpoint, the actors' step counts; repeat its flags (e.g. "
                        "--config <run-dir>/command.toml); --minutes counts its earlier "
                        "segments")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--demos", default=None, metavar="DIR",
                   help="a demonstration set (vtt demos record) or a LeRobot dataset the "
                        "replay mixes into batches")
    p.add_argument("--demo-ratio", type=non_negative_float, default=0.5,
                   help="fraction of every model and SAC batch drawn from --demos")
    p.add_argument("--weights-key", default=None, metavar="FILE",
                   help="the key the learner signs weights with and the actors check "
                        "(default: the run folder's weights.key, made on the first start)")
    p.add_argument("--min-steps", type=non_negative_int, default=UP.min_env_steps,
                   help="random env steps before updates, split over the actors (default: "
                        "the learning recipe's, services/run_spec.py)")
    p.add_argument("--pretrain", type=non_negative_int, default=UP.pretrain_updates,
                   help="model pre-training updates (default: the learning recipe's)")
    p.add_argument("--updates-per-step", type=non_negative_float, default=UP.updates_per_step,
                   help="SLAC iterations per env step, held by the replay's rate limiter "
                        "(default: the learning recipe's)")
    p.add_argument("--eval-every", type=non_negative_int, default=UP.eval_every_steps,
                   help="env steps between the learner's evaluations")
    p.add_argument("--eval-episodes", type=non_negative_int, default=UP.eval_episodes)
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads per process")
    p.add_argument("--router-port", type=positive_int, default=None,
                   help="the router's TCP port on 127.0.0.1 (default 7447, or any free one)")
    p.add_argument("--progress-every", type=non_negative_float, default=10.0,
                   help="seconds between progress lines (0: none)")
    p.add_argument("--stop-timeout", type=positive_float, default=60.0,
                   help="seconds a process has to exit after SIGTERM before it is killed")


def config(args: argparse.Namespace) -> UpConfig:
    """The UpConfig these arguments describe; with no flags, `UpConfig()` itself."""
    return UpConfig(
        task=args.task, fusion=args.fusion, preset=args.preset, overrides=list(args.overrides),
        actors=args.actors, num_envs=args.num_envs, minutes=args.minutes, run=args.run,
        run_root=args.runs, run_dir=args.run_dir, seed=args.seed,
        min_env_steps=args.min_steps, pretrain_updates=args.pretrain,
        updates_per_step=args.updates_per_step, eval_every_steps=args.eval_every, eval_episodes=args.eval_episodes, threads=args.threads,
        progress_every_s=args.progress_every, stop_timeout_s=args.stop_timeout,
        router_port=args.router_port, resume=args.resume, demos=args.demos,
        demo_ratio=args.demo_ratio, weights_key=args.weights_key,
        tensorboard=args.tensorboard == "on", video_episodes=args.video_episodes,
    )


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from services.builder import install_stop_signals
    from services.commands import command_file
    from services.launch.up import Up

    cfg = config(args)
    stop = install_stop_signals()
    up = Up(cfg)
    command_file.save(args, up.folder)
    summary = up.run(stop)
    print(json.dumps(summary), flush=True)
    if summary["failure"]:
        print(f"vtt up: {summary['failure']}", file=sys.stderr, flush=True)
        return 1
    return 0
