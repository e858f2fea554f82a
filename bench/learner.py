"""`vtt bench learner`: seconds per SLAC iteration (model + SAC + alignment step).

Builds the agent of a preset, fills in-memory batches of the contract's shapes with random data
(model and misaligned batches of `latent.batch_size`, a SAC batch of `sac.batch_size`), runs
warm-up iterations, then times `--iters` iterations, each part on its own. Torch threads are set
to `--threads` (2, as the reference's figures). The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

COMMAND = ("bench", "learner")
HELP = "time a SLAC iteration (model + SAC + alignment) of a preset on random batches"

# The reference code (yich7045/Visuo-Tactile-Transformers-for-Manipulation) at paper size on the
# project's 2-core machine, 2 threads, seconds per part.
REFERENCE_S = {
    "vtt": {"model": 5.17, "sac": 13.64, "alignment": 3.28, "iteration": 22.1},
    "concat": {"model": 1.07, "sac": 1.06, "alignment": 0.22, "iteration": 2.35},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="paper", help="config preset (paper, real, cpu)")
    parser.add_argument("--fusion", default="vtt", help="fusion encoder (vtt, concat, poe, mult)")
    parser.add_argument("--iters", type=int, default=3, help="timed iterations")
    parser.add_argument("--warmup", type=int, default=1, help="untimed iterations first")
    parser.add_argument("--bf16", action="store_true", help="bfloat16 autocast of encoder/decoder")
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:N]")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument(
        "--critic-grad-to-encoder", action="store_true",
        help="let the critic's gradient reach the encoder (the paper's choice)",
    )
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    import torch

    from vtt.agent import SlacAgent, random_batch
    from vtt.config import preset

    if args.iters < 1 or args.warmup < 0 or args.threads < 1:
        raise ValueError("--iters and --threads must be >= 1 and --warmup >= 0")
    torch.set_num_threads(args.threads)
    cfg = preset(
        args.preset, fusion={"name": args.fusion}, device=args.device, bf16=args.bf16,
        sac={"critic_grad_to_encoder": args.critic_grad_to_encoder},
    )
    agent = SlacAgent(cfg)
    rng = np.random.default_rng(0)
    s, a = cfg.seq_len, cfg.action_dim
    model_batch = random_batch(cfg.latent.batch_size, s, a, rng, contact_rate=0.3, done_rate=0.0)
    sac_batch = random_batch(cfg.sac.batch_size, s, a, rng, contact_rate=0.3, done_rate=0.0)
    misaligned = random_batch(cfg.latent.batch_size, s, a, rng, contact_rate=0.3, done_rate=0.0)
    device = agent.device
    print(f"bench learner: preset={args.preset} fusion={args.fusion} device={device} "
          f"bf16={args.bf16} threads={args.threads} batch model={cfg.latent.batch_size} "
          f"sac={cfg.sac.batch_size}", file=sys.stderr)

    def timed(fn, batch) -> tuple[float, float]:
        start, cpu_start = time.perf_counter(), time.process_time()
        fn(batch)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - start, time.process_time() - cpu_start

    parts = {"model": agent.update_model, "sac": agent.update_sac,
             "alignment": agent.update_alignment}
    batches = {"model": model_batch, "sac": sac_batch, "alignment": misaligned}
    for _ in range(args.warmup):
        for name, fn in parts.items():
            timed(fn, batches[name])
    times: dict[str, list[float]] = {name: [] for name in parts}
    cpu_times: dict[str, list[float]] = {name: [] for name in parts}
    for i in range(args.iters):
        for name, fn in parts.items():
            wall, cpu = timed(fn, batches[name])
            times[name].append(wall)
            cpu_times[name].append(cpu)
        total = sum(times[name][-1] for name in parts)
        print(f"iter {i + 1}/{args.iters}: {total:.3f} s", file=sys.stderr)

    result = {
        "preset": args.preset, "fusion": args.fusion, "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "bf16": args.bf16, "threads": args.threads, "iters": args.iters,
        "critic_grad_to_encoder": args.critic_grad_to_encoder,
        "model_batch": cfg.latent.batch_size, "sac_batch": cfg.sac.batch_size,
    }
    for name in parts:
        result[f"{name}_s"] = statistics.median(times[name])
    result["iteration_s"] = sum(result[f"{name}_s"] for name in parts)
    # Process CPU seconds (all threads): less sensitive than wall time to other load on the
    # machine; on an idle machine wall >= cpu / threads.
    for name in parts:
        result[f"{name}_cpu_s"] = statistics.median(cpu_times[name])
    result["iteration_cpu_s"] = sum(result[f"{name}_cpu_s"] for name in parts)
    result["iteration_cpu_per_thread_s"] = result["iteration_cpu_s"] / args.threads
    result["iterations_per_s"] = 1.0 / result["iteration_s"]
    ref = REFERENCE_S.get(args.fusion) if args.preset == "paper" else None
    if ref is not None:
        result["reference_s"] = ref
        result["speedup"] = ref["iteration"] / result["iteration_s"]

    print(f"{'part':<10} {'wall (s)':>10} {'cpu (s)':>10} {'reference (s)':>14}")
    for name in [*parts, "iteration"]:
        ref_text = f"{ref[name]:.2f}" if ref else "-"
        print(f"{name:<10} {result[f'{name}_s']:>10.3f} {result[f'{name}_cpu_s']:>10.3f} "
              f"{ref_text:>14}")
    if ref is not None:
        print(f"speed-up vs reference: {result['speedup']:.2f}x (reference: the VTT code, "
              "2 threads, same machine type)")
    if args.json:
        print(json.dumps(result))
    return 0
