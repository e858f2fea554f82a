"""`vtt local`: replay, learner and actor envs in one process (one in-process Zenoh session)."""

from __future__ import annotations

import argparse
import json

COMMAND = ("local",)
HELP = "train in one process: replay + learner + actor envs on an in-process Zenoh session"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="reach",
                   choices=("reach", "pushing", "picking", "door", "peg_insertion"))
    p.add_argument("--fusion", default="vtt", choices=("vtt", "concat", "poe", "mult"))
    p.add_argument("--preset", default="cpu", choices=("cpu", "real", "paper"))
    p.add_argument("--steps", type=int, default=4000, help="env-step budget (default 4000)")
    p.add_argument("--num-envs", type=int, default=2, help="envs in the actor")
    p.add_argument("--min-steps", type=int, default=None,
                   help="random initial collection before updates (default: min(500, steps/4))")
    p.add_argument("--pretrain", type=int, default=None,
                   help="model pre-training updates (default: min(50, steps/40))")
    p.add_argument("--updates-per-step", type=float, default=0.05,
                   help="SLAC iterations per env step, held by the replay's rate limiter")
    p.add_argument("--eval-every", type=int, default=None,
                   help="env steps between evaluations (default: steps/4)")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--max-updates", type=int, default=None, help="stop after this many iterations")
    p.add_argument("--run-dir", default=None, help="default: runs/<task>-<fusion>-<timestamp>")
    p.add_argument("--runs", default="runs", help="folder for new run folders")
    p.add_argument("--resume", action="store_true",
                   help="continue --run-dir (or the newest runs/<task>-<fusion>-*) from its checkpoint")
    p.add_argument("--metrics-port", type=int, default=9100,
                   help="Prometheus /metrics port (0: any free; -1: none)")
    p.add_argument("--threads", type=int, default=2, help="torch threads of the process")
    p.add_argument("--device", default="cpu", help="learner device: cpu, cuda, auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--progress-every", type=float, default=5.0, help="seconds between progress lines")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="agent config override, e.g. sac.batch_size=16 (repeatable)")
    p.add_argument("--json", action="store_true", help="end with a JSON summary line on stdout")


def run(args: argparse.Namespace) -> int:
    import logging
    import sys

    from services.builder import install_stop_signals, parse_overrides
    from services.local import LocalConfig, run_local

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.steps < 100:
        raise SystemExit("--steps must be >= 100")
    cfg = LocalConfig(
        task=args.task, fusion=args.fusion, preset=args.preset, env_steps=args.steps,
        num_envs=args.num_envs,
        min_env_steps=args.min_steps if args.min_steps is not None else min(500, args.steps // 4),
        pretrain_updates=args.pretrain if args.pretrain is not None else min(50, args.steps // 40),
        updates_per_step=args.updates_per_step,
        eval_every_steps=args.eval_every if args.eval_every is not None else max(1, args.steps // 4),
        eval_episodes=args.eval_episodes, max_updates=args.max_updates,
        run_dir=args.run_dir, run_root=args.runs, resume=args.resume,
        metrics_port=None if args.metrics_port < 0 else args.metrics_port,
        threads=args.threads, device=args.device, seed=args.seed,
        progress_every_s=args.progress_every, agent_overrides=parse_overrides(args.overrides),
    )
    stop = install_stop_signals()
    summary = run_local(cfg, stop)
    print(f"done in {summary['wall_s']:.0f}s: env_steps={summary['env_steps']} "
          f"updates={summary['updates']} final eval success={summary['final_eval_success']}\n"
          f"outputs in {summary['run_dir']}: config.json, checkpoints/latest.pt, eval.csv, "
          f"eval.png, baseline.json, summary.json", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0
