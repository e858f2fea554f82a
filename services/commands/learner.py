"""`vtt learner`: train VTT-SLAC from the replay's batches and broadcast weights to the actors."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.builder import (
    add_watch_arguments,
    identifier,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)
from services.errors import UserError

TAKES_CONFIG = True  # --config FILE.toml (services/commands/command_file.py)
COMMAND = ("learner",)
HELP = "run the learner: SLAC updates from replay batches, weights to actors, checkpoints, eval"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from services.builder import add_agent_arguments, add_zenoh_arguments

    add_zenoh_arguments(p)
    p.add_argument("--task", default="reach",
                   choices=("reach", "pushing", "picking", "door", "peg_insertion"),
                   help="task of the evaluation env (and the action size)")
    add_agent_arguments(p)
    p.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    p.add_argument("--bf16", action="store_const", const=True, default="auto",
                   help="bfloat16 autocast of the encoder and decoder (default: on where the "
                        "device has bf16 units, e.g. a CPU with avx512_bf16 or AMX; "
                        "--set bf16=false for fp32)")
    p.add_argument("--run-dir", default=None, help="default: runs/<task>-<fusion>-<timestamp>")
    p.add_argument("--resume", action="store_true",
                   help="continue from --run-dir's checkpoint (an error if it holds none)")
    p.add_argument("--resume-if-any", action="store_true",
                   help="continue from --run-dir's checkpoint when it holds one, else start "
                        "fresh there (a container that restarts on its volume)")
    p.add_argument("--replay-id", type=identifier, default="replay")
    p.add_argument("--min-steps", type=non_negative_int, default=1000,
                   help="initial collection (env steps)")
    p.add_argument("--pretrain", type=non_negative_int, default=100,
                   help="model pre-training updates")
    p.add_argument("--steps", type=positive_int, default=20_000, help="env-step budget")
    p.add_argument("--max-updates", type=non_negative_int, default=None,
                   help="stop after this many iterations")
    p.add_argument("--publish-every", type=positive_int, default=10,
                   help="iterations between weights")
    p.add_argument("--checkpoint-every", type=positive_int, default=200, help="iterations")
    p.add_argument("--eval-every", type=non_negative_int, default=2000,
                   help="env steps between evaluations (0: none)")
    p.add_argument("--eval-episodes", type=non_negative_int, default=5)
    p.add_argument("--eval-workers", type=positive_int, default=2,
                   help="evaluation envs in worker processes, stepped in parallel (1: in-process)")
    p.add_argument("--prefetch", type=positive_int, default=2,
                   help="requests in flight per batch kind")
    p.add_argument("--threads", type=positive_int, default=2, help="torch threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--replay-silence", type=positive_float, default=30.0,
                   help="warn when the replay has not answered for this many seconds")
    p.add_argument("--progress-every", type=non_negative_float, default=10.0,
                   help="seconds between progress lines on stderr (0: none)")
    p.add_argument("--json", action="store_true", help="end with a JSON summary line")
    p.add_argument("--weights-key", default=None, metavar="FILE",
                   help="sign the weights with this key (vtt weights-key new FILE); give the "
                        "actors the same file")
    add_watch_arguments(p)
    from vtt.envs import add_env_set_argument

    add_env_set_argument(p)  # the evaluation env's options: give the actors' the same


def resumable(folder: str, resume: bool, resume_if_any: bool) -> bool:
    """Whether the learner continues `folder`'s checkpoint. `--resume` wants one there;
    `--resume-if-any` continues one if present; without either, a folder that holds one is
    refused rather than overwritten."""
    from vtt.learning.checkpoint import find_latest

    held = find_latest(Path(folder) / "checkpoints") is not None
    if resume and not held:
        raise UserError(f"--resume: {folder} holds no learner checkpoint "
                        "(checkpoints/latest.pt); leave out --resume to start a run there")
    if held and not (resume or resume_if_any):
        raise UserError(f"{folder} already holds a learner run (checkpoints/latest.pt): pass "
                        "--resume to continue it, or choose another --run-dir")
    return held


def config(args: argparse.Namespace, folder: str, resume: bool):
    """The LearnerConfig these arguments describe for the run folder `folder` (`resume`: it
    continues the checkpoint there); `argv` gives the arguments back."""
    from services.learner.config import LearnerConfig
    from services.run_spec import eval_seed
    from vtt.envs import parse_env_sets

    try:
        return LearnerConfig(
            run=args.run, task=args.task, run_dir=folder, replay_id=args.replay_id,
            min_env_steps=args.min_steps, pretrain_updates=args.pretrain,
            env_steps=args.steps, max_updates=args.max_updates,
            publish_every=args.publish_every, checkpoint_every=args.checkpoint_every,
            eval_every_steps=args.eval_every, eval_episodes=args.eval_episodes,
            eval_workers=args.eval_workers, prefetch_depth=args.prefetch, resume=resume,
            eval_seed=eval_seed(args.seed),
            env_overrides=parse_env_sets(args.task, args.env_sets),
            replay_silence_s=args.replay_silence, weights_key=args.weights_key,
            tensorboard=args.tensorboard == "on", video_episodes=args.video_episodes)
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def argv(cfg, agent: list[str], seed: int, connect: list[str], threads: int = 2,
         progress_every_s: float = 10.0, summary_json: bool = False) -> list[str]:
    """`vtt learner`'s arguments for `cfg` (a LearnerConfig) with the agent flags `agent`
    (--fusion, --preset, --set: what the actors take too) and the run seed `seed`: the inverse
    of `config` for the fields this command exposes. `cfg.resume` asks for `--resume-if-any`
    (a learner restarted before its first checkpoint starts afresh)."""
    from services.builder import repeated
    from services.run_spec import eval_seed
    from vtt.envs import format_env_sets

    if cfg.eval_seed != eval_seed(seed):
        raise ValueError(f"the learner's eval_seed {cfg.eval_seed} is not run seed {seed}'s "
                         f"({eval_seed(seed)}): `vtt learner` derives it from --seed")
    out = ["learner", "--run", cfg.run, *repeated("--connect", connect),
           "--task", cfg.task, *agent, "--run-dir", cfg.run_dir, "--replay-id", cfg.replay_id,
           "--min-steps", str(cfg.min_env_steps), "--pretrain", str(cfg.pretrain_updates),
           "--steps", str(cfg.env_steps), "--publish-every", str(cfg.publish_every),
           "--checkpoint-every", str(cfg.checkpoint_every),
           "--eval-every", str(cfg.eval_every_steps), "--eval-episodes", str(cfg.eval_episodes),
           "--eval-workers", str(cfg.eval_workers), "--prefetch", str(cfg.prefetch_depth),
           "--replay-silence", repr(float(cfg.replay_silence_s)), "--seed", str(seed),
           "--threads", str(threads), "--progress-every", repr(float(progress_every_s)),
           "--tensorboard", "on" if cfg.tensorboard else "off",
           "--video-episodes", str(cfg.video_episodes),
           *repeated("--env-set", format_env_sets(cfg.env_overrides))]
    if cfg.max_updates is not None:
        out += ["--max-updates", str(cfg.max_updates)]
    if cfg.weights_key:
        out += ["--weights-key", cfg.weights_key]
    if cfg.resume:
        out.append("--resume-if-any")
    if summary_json:
        out.append("--json")
    return out


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from dataclasses import asdict

    from services.builder import (
        agent_config,
        parse_overrides,
        run_dir,
        set_torch_threads,
        zenoh_config,
    )
    from services.commands import command_file
    from services.errors import writable_dir
    from services.learner.learner import Learner
    from services.progress import learner_line
    from services.role import RoleProcess
    from vtt.config import to_dict
    from vtt.learning.checkpoint import write_json

    if (args.resume or args.resume_if_any) and not args.run_dir:
        raise UserError("--resume needs --run-dir (the folder holding checkpoints/)")
    folder = args.run_dir or str(run_dir(args.task, args.fusion))
    resume = resumable(folder, args.resume, args.resume_if_any)
    writable_dir(folder, "--run-dir")
    set_torch_threads(args.threads)
    cfg = config(args, folder, resume)
    agent_cfg = agent_config(args.preset, args.fusion, args.task, device=args.device,
                             seed=args.seed, bf16=args.bf16,
                             overrides=parse_overrides(args.overrides))
    with RoleProcess("learner", zenoh_config(args)) as proc:
        learner = Learner(proc.session, cfg, agent_cfg, proc.metrics)
        proc.closes(learner.close)  # the final checkpoint
        write_json(learner.run_dir / "config.json",
                   {"learner": asdict(cfg), "agent": to_dict(agent_cfg)})
        command_file.save(args, learner.run_dir)
        learner.start()
        t0 = time.monotonic()
        proc.serve(args.metrics_port, args.metrics_addr,
                   f"learner ready run={cfg.run} run_dir={folder} device={learner.agent.device} "
                   f"resume={resume} counters={learner.counters}",
                   lambda: learner_line(t0, learner), args.progress_every)
        summary = learner.run(proc.stop)
    summary["run_dir"] = folder
    summary["counters"] = dict(learner.counters)
    print(f"learner done: {summary}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0
