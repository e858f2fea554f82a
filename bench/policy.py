"""`vtt bench policy`: milliseconds per actor policy step (encode the newest frames + actor head).

Builds the `Policy` of a preset for E envs on `--device` (the CPU, where actors run, by default)
with `--threads` torch threads (1, as the target: one core), feeds random observations, and
times `act` after warm-up (on CUDA each step includes the host-to-device copy of the
observation and the copy of the actions back, as an actor would see it). Also times the
reference's way for comparison: re-encoding all S frames of the history every step. With an
alignment head it also times what the vision-touch guard adds to a step (`guard_ms`: reading
the act's logits and updating the smoothed score and the rule, `vtt.guard.Guard`; no second
encoder forward). The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

COMMAND = ("bench", "policy")
HELP = "time the actor-side policy step (cached per-frame features) of a preset"

# The VTT reference code at paper size, one env, re-encoding 8 frames each step: measured on
# 2026-12-13 on that session's 2-core machine. Machines differ 1x-2x between sessions, so it is
# printed as the peer's figure with where it was measured, never divided into this run's.
REFERENCE_MS = 38.0
REFERENCE_MEASURED = "2026-12-13, on another session's 2-core machine"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="paper", help="config preset (paper, real, cpu, tiny)")
    parser.add_argument("--fusion", default="vtt", help="fusion encoder (vtt, concat, poe, mult)")
    parser.add_argument("--envs", type=int, default=1, help="E: envs batched in one step")
    parser.add_argument("--steps", type=int, default=50, help="timed steps")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--bf16", action="store_true", help="bfloat16 autocast of the encoder")
    parser.add_argument("--device", default="cpu", help="cpu, cuda[:N] or auto")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="agent config override (repeatable)")
    parser.add_argument("--explore", action="store_true", help="sample actions (else the mean)")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    import torch

    from vtt.config import preset
    from vtt.policy import Policy

    if args.envs < 1 or args.steps < 1 or args.threads < 1 or args.warmup < 0:
        raise ValueError("--envs, --steps and --threads must be >= 1, --warmup >= 0")
    torch.set_num_threads(args.threads)
    from services.builder import parse_overrides

    over = parse_overrides(args.overrides)
    over["fusion"] = {**over.get("fusion", {}), "name": args.fusion}
    cfg = preset(args.preset, device="cpu", **over)
    policy = Policy(cfg, num_envs=args.envs, bf16=args.bf16, device=args.device)
    device = policy.device

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)
    rng = np.random.default_rng(0)
    e = args.envs
    obs = [
        {
            "rgb": rng.integers(0, 256, (e, 3, 84, 84), dtype=np.uint8),
            "wrench": (rng.standard_normal((e, 6)) * 10).astype(np.float32),
        }
        for _ in range(8)
    ]
    policy.reset()
    for i in range(args.warmup):
        policy.act(obs[i % len(obs)], explore=args.explore)
    times = []
    for i in range(args.steps):
        start = time.perf_counter()
        policy.act(obs[i % len(obs)], explore=args.explore)
        times.append((time.perf_counter() - start) * 1e3)

    guard_ms = None
    if policy.heads() is not None:
        from vtt.guard import Guard, GuardConfig

        guard = Guard(GuardConfig(threshold=0.5), e)
        spent = []
        for _ in range(args.steps):
            start = time.perf_counter()
            heads = policy.heads()
            guard.update(heads[0], heads[1], np.zeros(e))
            spent.append((time.perf_counter() - start) * 1e3)
        guard_ms = statistics.median(spent)

    # The reference's way: every step re-encodes the S frames of the history.
    s = cfg.seq_len
    rgb = torch.from_numpy(np.concatenate([o["rgb"] for o in obs])[: s * e]).to(device)
    wrench = torch.from_numpy(np.concatenate([o["wrench"] for o in obs])[: s * e]).to(device)
    full = []
    with torch.no_grad():
        for i in range(max(3, args.steps // 5) + 1):
            start = time.perf_counter()
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16):
                features = policy.encoder(rgb, wrench).feature.view(e, s, -1)
            policy.actor(torch.cat([features.reshape(e, -1), policy.actions.reshape(e, -1)], -1))
            sync()
            if i:  # the first is warm-up
                full.append((time.perf_counter() - start) * 1e3)

    step_ms = statistics.median(times)
    result = {
        "preset": args.preset, "fusion": args.fusion, "envs": e, "threads": args.threads,
        "bf16": args.bf16, "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "step_ms": step_ms, "step_ms_per_env": step_ms / e,
        "step_ms_p90": float(np.percentile(times, 90)),
        "guard_ms": guard_ms,
        "reencode_step_ms": statistics.median(full),
        "reference_ms": REFERENCE_MS if args.preset == "paper" and args.fusion == "vtt" else None,
        "reference_measured": REFERENCE_MEASURED,
    }
    print(f"policy step on {device}, {e} env(s), {args.threads} thread(s): {step_ms:.2f} ms "
          f"({step_ms / e:.2f} ms/env); re-encoding all {s} frames: "
          f"{result['reencode_step_ms']:.2f} ms", file=sys.stderr)
    if result["reference_ms"]:
        print(f"reference code: {REFERENCE_MS:.0f} ms per step (one env), measured "
              f"{REFERENCE_MEASURED}: not this machine, so no ratio is given", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 0
