"""`vtt guard calibrate`: the guard's threshold from clean episodes, for a false-alarm rate.

Runs `--episodes` clean deterministic episodes of the checkpoint (reset seeds `--seed` on, a
range of their own), records every step's guard score (vtt/guard.py) and picks the threshold
at which the rule (smoothing `--window`, `--k` steps) fires on at most `--false-alarm-rate`
of those steps. Writes the calibration file the actors read (`vtt actor --guard FILE`, or
the robot config's `guard.calibration`): default `<run>/guard.json`. The rate can only be
resolved to about 1 / (the steps recorded): 1 in 1,000 steps needs a few thousand.

The file also arms the frozen-image rule (`--frozen-k`, default 5: that many consecutive
frames bit-identical to the one before stop an env). The same clean episodes count how often
it would fire (`frozen_alarm_rate`); if it fires on any clean step (a scene that stands
still, as a simulator's can), the file leaves it off (`frozen_k` 0) and says so.
"""

from __future__ import annotations

import argparse
import json

from services.builder import positive_int
from services.errors import UserError

COMMAND = ("guard", "calibrate")
OMP_PASSIVE = True
HELP = "pick the vision-touch guard's threshold from clean episodes (writes guard.json)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True,
                   help="a checkpoint file or a run folder (best.pt when present)")
    p.add_argument("--which", choices=("best", "latest"), default=None)
    p.add_argument("--task", default=None, help="default: the checkpoint's task")
    p.add_argument("--episodes", type=positive_int, default=20)
    p.add_argument("--seed", type=int, default=30_000, help="reset seed of the first episode")
    p.add_argument("--max-steps", type=positive_int, default=None,
                   help="steps per episode (default: the task's)")
    p.add_argument("--false-alarm-rate", type=float, default=1e-3,
                   help="alarms per clean step the threshold allows (default 1 in 1,000)")
    p.add_argument("--k", type=positive_int, default=5, help="steps above threshold that stop")
    p.add_argument("--two-sided", action="store_true",
                   help="also a low bound: scores below it count too (half the false-alarm "
                        "rate for each side)")
    p.add_argument("--window", type=positive_int, default=5, help="steps in the smoothed score")
    p.add_argument("--frozen-k", type=int, default=5,
                   help="repeated frames that stop an env (the frozen-image rule; 0: off)")
    p.add_argument("--contact-weight", type=float, default=0.0,
                   help="share of the contact-head disagreement in the score, in [0, 1]")
    p.add_argument("--out", default=None, help="the calibration file (default <run>/guard.json)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    from vtt.envs import add_env_set_argument

    add_env_set_argument(p)


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    import numpy as np

    from services.builder import set_torch_threads
    from vtt.envs import parse_env_sets
    from vtt.guard import GuardConfig, calibrate, same_frame_runs, save_calibration, step_scores
    from vtt.learning.guard_runs import guard_episodes, load_actor

    set_torch_threads(args.threads)
    try:
        GuardConfig(k=args.k, window=args.window, contact_weight=args.contact_weight,
                    frozen_k=args.frozen_k)
        cfg, weights, meta = load_actor(args.checkpoint, args.which)
        task = args.task or meta["task"]
        if not task:
            raise ValueError(f"checkpoint {meta['checkpoint']} names no task; pass --task")
        if cfg.alignment_step == "shared":
            print(f"guard calibrate: warning: {meta['checkpoint']} trained its alignment head "
                  "with the shared step (alignment_step=shared), which left it at chance in "
                  "every run measured; a guard on it sees little. Train the checkpoint to "
                  "guard with --set alignment_step=own; `vtt bench alignment` says whether "
                  "a head learned (docs/RESULTS.md)", file=sys.stderr, flush=True)
        overrides = {**meta["env_overrides"], **parse_env_sets(task, args.env_sets)}
        if overrides.get("fault"):
            raise ValueError("calibration runs clean episodes: drop fault= from --env-set")
        episodes = guard_episodes(
            cfg, weights, task, range(args.seed, args.seed + args.episodes), overrides,
            args.max_steps,
            progress=lambda d, n: print(f"calibrate: {d}/{n} clean episodes", file=sys.stderr,
                                        flush=True))
        scores = [step_scores(e["align"], e["contact_logit"], e["contact"], args.contact_weight)
                  for e in episodes]
        record = calibrate(scores, args.false_alarm_rate, args.k, args.window,
                           two_sided=args.two_sided)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    frozen_k, frozen_rate = args.frozen_k, None
    if frozen_k > 0:
        fired = np.concatenate([same_frame_runs(e["same_frame"]) >= frozen_k for e in episodes])
        frozen_rate = float(fired.mean()) if len(fired) else 0.0
        if frozen_rate > 0:
            print(f"guard calibrate: the frozen-image rule (k={frozen_k}) would fire on "
                  f"{frozen_rate:.4f} of the clean steps (the scene repeated a frame "
                  f"{frozen_k} times): left off (frozen_k 0)", file=sys.stderr, flush=True)
            frozen_k = 0
    record |= {"frozen_k": frozen_k, "frozen_alarm_rate": frozen_rate}
    folder = Path(args.checkpoint)
    out = Path(args.out) if args.out else (folder if folder.is_dir() else folder.parent) / "guard.json"
    record |= {"contact_weight": args.contact_weight, "task": task,
               "fusion": cfg.fusion.name, "checkpoint": meta["checkpoint"],
               "checkpoint_env_steps": meta["env_steps"], "seed": args.seed,
               "env_overrides": overrides}
    try:
        save_calibration(out, record)
    except OSError as exc:
        raise UserError(f"cannot write the calibration file {str(out)!r}: {exc}") from exc
    band = "" if record["low"] is None else f", low {record['low']:.4f}"
    frozen = f", frozen-image rule k={frozen_k}" if frozen_k else ", frozen-image rule off"
    print(f"guard calibrate: threshold {record['threshold']:.4f}{band} (k={args.k}, window "
          f"{args.window}{frozen}) for {args.false_alarm_rate:g} false alarms per step over "
          f"{record['steps']} clean steps of {args.episodes} episodes; wrote {out}",
          file=sys.stderr)
    if args.json:
        print(json.dumps(record), flush=True)
    return 0
