"""`vtt bench guard`: how well the vision-touch guard detects each injected sensor fault.

Runs `--episodes` clean episodes of the checkpoint and, on the same reset seeds, the same
number with each fault of `vtt.faults` starting at step `--fault-start`, and records every
step's guard score (vtt/guard.py; the policy's mean action, as an evaluation). The threshold
comes from `--calibration FILE` (`vtt guard calibrate`) or, without one, is calibrated here
on `--calibration-episodes` clean episodes of other seeds for `--false-alarm-rate`.
`--untrained` runs the checkpoint's config with freshly initialised weights instead.

Per fault:
- `auc`: ROC AUC of the smoothed score (with `--contact-weight`'s contact term, default 0)
  at steps from the fault's start on, faulty episodes against the clean episodes' same steps
  (0.5: no better than chance); `auc_step` the same on the unsmoothed step score,
  `auc_align_only` with no contact term, `auc_contact` with the contact term weighted 0.5,
  `auc_two_sided` that of the smoothed score's distance from the clean steps' median (what
  a two-sided band sees: `--two-sided`);
  `auc_step_touching` / `auc_step_free` the step score's on the steps at which the hand truly
  touches something / does not (None where a side has no step), `touching_share` the faulty
  episodes' share of touching steps;
- `detected`: the share of faulty episodes in which the rule (threshold, k; with
  `--two-sided` also below `low`) trips at or after
  the fault's start; `delay_steps`: the median steps from the start to the trip (None if none
  tripped);
- `frozen_detected` / `frozen_delay_steps`: the same for the frozen-image rule (`--frozen-k`
  consecutive frames bit-identical to the one before; vtt/guard.py), and `detected_any` the
  share in which either rule trips (what the armed guard does);
- and for the clean episodes `false_alarm_rate`: the share of clean steps at which the rule
  would fire (the calibration's measure) and `false_alarm_episodes`; `frozen_false_alarm_rate`
  and `frozen_false_alarm_episodes` the frozen-image rule's.

The last line of stdout is one JSON object (`--json`).
"""

from __future__ import annotations

import argparse
import json
import sys

COMMAND = ("bench", "guard")
OMP_PASSIVE = True
HELP = "detection AUC, delay and false alarms of the vision-touch guard per injected fault"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from services.builder import positive_int

    p.add_argument("--checkpoint", required=True, help="a checkpoint file or a run folder")
    p.add_argument("--which", choices=("best", "latest"), default=None)
    p.add_argument("--task", default=None, help="default: the checkpoint's task")
    p.add_argument("--episodes", type=positive_int, default=4, help="per condition")
    p.add_argument("--seed", type=int, default=40_000, help="reset seed of the first episode")
    p.add_argument("--max-steps", type=positive_int, default=80, help="steps per episode")
    p.add_argument("--fault-start", type=int, default=20, help="step at which faults start")
    p.add_argument("--faults", default=None,
                   help="comma-separated subset of the faults (default: all of vtt.faults)")
    p.add_argument("--calibration", default=None, help="a `vtt guard calibrate` file")
    p.add_argument("--calibration-episodes", type=positive_int, default=4)
    p.add_argument("--false-alarm-rate", type=float, default=1e-3)
    p.add_argument("--two-sided", action="store_true",
                   help="calibrate a band (threshold and low, half the rate each) and detect "
                        "scores below it too")
    p.add_argument("--k", type=positive_int, default=5)
    p.add_argument("--window", type=positive_int, default=5)
    p.add_argument("--frozen-k", type=int, default=5,
                   help="the frozen-image rule's consecutive repeated frames (0: not measured)")
    p.add_argument("--contact-weight", type=float, default=0.0,
                   help="w: the contact head's disagreement with the measured contact in the "
                        "step score, in [0, 1] (vtt/guard.py; `vtt guard calibrate "
                        "--contact-weight`): the rule, its calibration and `auc` use it")
    p.add_argument("--untrained", action="store_true",
                   help="the checkpoint's config with freshly initialised weights instead of "
                        "its trained ones (the baseline of what training buys)")
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument("--json", action="store_true", help="end with one JSON line")


def episode_scores(e: dict, weight: float = 0.0):
    """The step scores of one recorded episode, the contact term weighted `weight`."""
    from vtt.guard import step_scores

    return step_scores(e["align"], e["contact_logit"], e["contact"], weight)


def fault_figures(clean: list, faulty: list, start: int, threshold: float, k: int,
                  window: int, low: float | None = None, weight: float = 0.0,
                  frozen_k: int = 0) -> dict:
    """The per-fault figures of the module docstring from recorded episodes."""
    import numpy as np

    from vtt.guard import first_trip, roc_auc, same_frame_runs, smooth

    def tail(episodes, w=weight, smoothed=True, touching=None):
        out = []
        for e in episodes:
            s = episode_scores(e, w)
            s = smooth(s, window) if smoothed else s
            s = s[start:]
            if touching is not None:  # only the steps at which the hand (truly) touches or not
                s = s[(np.asarray(e["contact"])[start:] > 0) == touching]
            out.append(s)
        return np.concatenate(out) if out else np.zeros(0)

    delays, detected, frozen_delays, frozen_detected, any_detected = [], 0, [], 0, 0
    for e in faulty:
        m = smooth(episode_scores(e, weight), window)
        trip = first_trip(m, threshold, k, start=start, low=low)
        if trip is not None:
            detected += 1
            delays.append(trip - start)
        frozen = None
        if frozen_k > 0:
            runs = same_frame_runs(e["same_frame"])
            hits = np.flatnonzero((runs >= frozen_k) & (np.arange(len(runs)) >= start))
            frozen = int(hits[0]) if len(hits) else None
            if frozen is not None:
                frozen_detected += 1
                frozen_delays.append(frozen - start)
        any_detected += trip is not None or frozen is not None
    steps_after = sum(max(0, e["length"] - start) for e in faulty)
    return {
        "auc": roc_auc(tail(faulty), tail(clean)),
        "auc_step": roc_auc(tail(faulty, smoothed=False), tail(clean, smoothed=False)),
        "auc_align_only": roc_auc(tail(faulty, 0.0), tail(clean, 0.0)),
        "auc_contact": roc_auc(tail(faulty, 0.5), tail(clean, 0.5)),
        # the smoothed score's distance from the clean steps' median, either way: what a
        # two-sided band sees (a fault may make the head surer of alignment than clean steps)
        "auc_two_sided": roc_auc(np.abs(tail(faulty) - np.median(tail(clean))),
                                 np.abs(tail(clean) - np.median(tail(clean)))),
        # the step score on steps in (true) contact, and on the others: a wrench carries the
        # pairing only where something touches, so free-space steps may be undecidable
        "auc_step_touching": roc_auc(tail(faulty, smoothed=False, touching=True),
                                     tail(clean, smoothed=False, touching=True)),
        "auc_step_free": roc_auc(tail(faulty, smoothed=False, touching=False),
                                 tail(clean, smoothed=False, touching=False)),
        "touching_share": (float(np.mean(np.concatenate(
            [np.asarray(e["contact"])[start:] > 0 for e in faulty]))) if steps_after else None),
        "detected": detected / len(faulty) if faulty else None,
        "delay_steps": float(np.median(delays)) if delays else None,
        "frozen_detected": frozen_detected / len(faulty) if faulty and frozen_k > 0 else None,
        "frozen_delay_steps": float(np.median(frozen_delays)) if frozen_delays else None,
        "detected_any": any_detected / len(faulty) if faulty else None,
        "episodes": len(faulty), "steps_after_start": int(steps_after),
        "mean_score_after_start": float(tail(faulty).mean()) if steps_after else None,
    }


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from services.builder import set_torch_threads
    from services.errors import UserError
    from vtt.faults import FAULTS
    from vtt.guard import (
        GuardConfig,
        calibrate,
        load_calibration,
        run_maximum,
        run_minimum,
        same_frame_runs,
        smooth,
    )
    from vtt.learning.guard_runs import guard_episodes, load_actor

    set_torch_threads(args.threads)
    t0 = time.monotonic()
    faults = FAULTS if args.faults is None else tuple(f.strip() for f in args.faults.split(","))
    try:
        for f in faults:
            if f not in FAULTS:
                raise ValueError(f"unknown fault {f!r}; known: {', '.join(FAULTS)}")
        if args.frozen_k < 0:
            raise ValueError(f"--frozen-k must be >= 0, got {args.frozen_k}")
        if not 0 <= args.fault_start < args.max_steps:
            raise ValueError(f"--fault-start must be in 0..{args.max_steps - 1}")
        GuardConfig(k=args.k, window=args.window, contact_weight=args.contact_weight)
        weight = args.contact_weight
        cfg, weights, meta = load_actor(args.checkpoint, args.which)
        if args.untrained:
            from vtt.agent import SlacAgent

            weights = SlacAgent(cfg).actor_weights()
            meta["env_steps"] = 0
        task = args.task or meta["task"]
        if not task:
            raise ValueError(f"checkpoint {meta['checkpoint']} names no task; pass --task")
        base = dict(meta["env_overrides"])

        def episodes(seed0, n, **fault):
            return guard_episodes(cfg, weights, task, range(seed0, seed0 + n),
                                  {**base, **fault}, args.max_steps)

        if args.calibration:
            cal = load_calibration(args.calibration)
            threshold, k, window = cal["threshold"], int(cal["k"]), int(cal["window"])
            low = cal.get("low")
            weight = float(cal.get("contact_weight", 0.0))
            cal_source = args.calibration
        else:
            cal_eps = episodes(args.seed + 10_000, args.calibration_episodes)
            cal = calibrate([episode_scores(e, weight) for e in cal_eps], args.false_alarm_rate,
                            args.k, args.window, two_sided=args.two_sided)
            threshold, k, window, low = cal["threshold"], args.k, args.window, cal["low"]
            cal_source = f"{args.calibration_episodes} clean episodes from seed {args.seed + 10_000}"
        band = "" if low is None else f", low {low:.4f}"
        print(f"bench guard: threshold {threshold:.4f}{band} (k={k}, window {window}, contact "
              f"weight {weight:g}) from "
              f"{cal_source}", file=sys.stderr, flush=True)
        clean = episodes(args.seed, args.episodes)
        per_fault = {}
        for f in faults:
            faulty = episodes(args.seed, args.episodes, fault=f, fault_start=args.fault_start)
            per_fault[f] = fault_figures(clean, faulty, args.fault_start, threshold, k, window,
                                         low, weight, args.frozen_k)
            r = per_fault[f]
            def fmt(v):
                return "n/a" if v is None else f"{v:.3f}"
            auc = (f"{fmt(r['auc'])} (two-sided {fmt(r['auc_two_sided'])}; step: touching "
                   f"{fmt(r['auc_step_touching'])}, free "
                   f"{fmt(r['auc_step_free'])}, touching share {fmt(r['touching_share'])})")
            frozen = ("" if r["frozen_detected"] is None else
                      f"; frozen-image rule {r['frozen_detected']:.2f} delay "
                      f"{r['frozen_delay_steps']}; either {r['detected_any']:.2f}")
            print(f"bench guard: {f:13s} auc {auc} detected {r['detected']:.2f} delay "
                  f"{r['delay_steps']} steps{frozen} ({time.monotonic() - t0:.0f}s)",
                  file=sys.stderr, flush=True)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    clean_scores = [episode_scores(e, weight) for e in clean]
    smoothed = [smooth(s, window) for s in clean_scores]
    runs = [(run_minimum(m, k) > threshold) | (run_maximum(m, k) < (-np.inf if low is None
                                                                    else low))
            for m in smoothed]  # whether the rule fires at each clean step
    clean_steps = sum(len(r) for r in runs)
    alarms = sum(int(r.sum()) for r in runs)
    frozen_runs = [same_frame_runs(e["same_frame"]) >= args.frozen_k for e in clean] \
        if args.frozen_k > 0 else []
    result = {
        "task": task, "checkpoint": meta["checkpoint"], "checkpoint_env_steps": meta["env_steps"],
        "fusion": cfg.fusion.name, "untrained": bool(args.untrained), "episodes": args.episodes, "seed": args.seed,
        "max_steps": args.max_steps, "fault_start": args.fault_start,
        "threshold": threshold, "low": low, "k": k, "window": window, "contact_weight": weight,
        "calibration": cal_source,
        "false_alarm_rate": alarms / clean_steps if clean_steps else None,
        "false_alarm_episodes": sum(bool(r.any()) for r in runs),
        "clean_steps": clean_steps, "frozen_k": args.frozen_k,
        "frozen_false_alarm_rate": (sum(int(r.sum()) for r in frozen_runs) / clean_steps
                                    if frozen_runs and clean_steps else None),
        "frozen_false_alarm_episodes": (sum(bool(r.any()) for r in frozen_runs)
                                        if frozen_runs else None),
        "clean_mean_score": float(np.mean(np.concatenate(clean_scores))),
        "faults": per_fault, "wall_s": round(time.monotonic() - t0, 1),
    }
    frozen = ("" if result["frozen_false_alarm_rate"] is None else
              f"; frozen-image rule {result['frozen_false_alarm_rate']:.4f} "
              f"({result['frozen_false_alarm_episodes']}/{args.episodes} episodes)")
    print(f"bench guard: false alarms {result['false_alarm_rate']:.4f} per clean step "
          f"({result['false_alarm_episodes']}/{args.episodes} episodes){frozen}, "
          f"{result['wall_s']}s", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 0
