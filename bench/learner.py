"""`vtt bench learner`: seconds per SLAC iteration (model + SAC + alignment step).

Builds the agent of a preset, fills in-memory batches of the contract's shapes with random data
(model and misaligned batches of `latent.batch_size`, a SAC batch of `sac.batch_size`), runs
warm-up iterations, then times `--iters` iterations, each part on its own. Torch threads are set
to `--threads` (2, as the reference's figures). The last line of stdout is one JSON object.

The roofline (on unless `--no-roofline`; after the timed iterations, which it does not touch):

- FLOPs: one more call of each step under torch's FLOP counter (forward, backward and the
  optimiser; `bench/_roofline.py`): `<step>_gflop`, `<step>_gflop_by_class` (matmul, conv,
  attention, other), and the achieved `<step>_gflop_per_s` = FLOPs / the timed median;
- the ceiling: `peak_gflop_per_s` {precision: GFLOP/s}, the best of large square matmuls on
  this device at `--threads` in the step's precision only (fp32, or bf16 with `--bf16`: a
  bf16 square on a CPU without bf16 units takes minutes), or every dtype of the saved JSON of
  `vtt bench matmul --json` with `--peak-json`; `<step>_fraction_of_peak` against it;
- the same shapes: the step's largest matmul shapes (dtype and transposed operands as run) are
  timed alone: `<step>_matmul_bound_s` is what its matmuls take at that speed, and
  `<step>_matmul_bound_share` that time over the step's;
- the rest: `--profile-iters` more calls of each step under torch.profiler, the self time of
  every op grouped into matmul, conv, attention, layer norms, elementwise, optimiser, copies,
  autograd bookkeeping and Python (what no op covers): `breakdown_s` and `breakdown_share`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

COMMAND = ("bench", "learner")
HELP = "time a SLAC iteration (model + SAC + alignment) of a preset on random batches"

# The reference code (yich7045/Visuo-Tactile-Transformers-for-Manipulation) at paper size, 2
# threads, seconds per part, measured on 2026-12-13 on that session's 2-core machine. The
# machine kind changes between sessions (1x-2x in speed), so these are printed beside this
# run's figures as the peer's, never divided into them: a ratio needs both timed on one machine.
REFERENCE_MEASURED = "2026-12-13, on another session's 2-core machine"
REFERENCE_S = {
    "vtt": {"model": 5.17, "sac": 13.64, "alignment": 3.28, "iteration": 22.1},
    "concat": {"model": 1.07, "sac": 1.06, "alignment": 0.22, "iteration": 2.35},
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="paper", help="config preset (paper, real, cpu, tiny)")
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
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE",
                        help="agent config override, e.g. sac.batch_size=16 (repeatable)")
    parser.add_argument("--no-roofline", dest="roofline", action="store_false",
                        help="only the timings: no FLOP count, matmul peak or profile")
    parser.add_argument("--peak-json", default=None,
                        help="a saved `vtt bench matmul --json` output (default: measure the peak)")
    parser.add_argument("--profile-iters", type=int, default=1,
                        help="profiled calls of each step for the time breakdown (0: none)")
    parser.add_argument("--shape-min-time", type=float, default=0.1,
                        help="seconds per matmul shape timed for the matmul bound")
    parser.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    import torch

    from services.builder import parse_overrides
    from vtt.agent import SlacAgent, random_batch
    from vtt.config import preset
    from vtt.hardware import bf16_units

    if args.iters < 1 or args.warmup < 0 or args.threads < 1 or args.profile_iters < 0:
        raise ValueError("--iters and --threads must be >= 1, --warmup and --profile-iters >= 0")
    torch.set_num_threads(args.threads)
    over = parse_overrides(args.overrides)
    over["fusion"] = {**over.get("fusion", {}), "name": args.fusion}
    over["sac"] = {**over.get("sac", {}), "critic_grad_to_encoder": args.critic_grad_to_encoder}
    cfg = preset(args.preset, device=args.device, **{"bf16": args.bf16, **over})
    agent = SlacAgent(cfg)
    rng = np.random.default_rng(0)
    s, a = cfg.seq_len, cfg.action_dim
    model_batch = random_batch(cfg.latent.batch_size, s, a, rng, contact_rate=0.3, done_rate=0.0)
    sac_batch = random_batch(cfg.sac.batch_size, s, a, rng, contact_rate=0.3, done_rate=0.0)
    misaligned = random_batch(cfg.latent.batch_size, s, a, rng, contact_rate=0.3, done_rate=0.0)
    device = agent.device
    units = bf16_units(str(device))
    print(f"bench learner: preset={args.preset} fusion={args.fusion} device={device} "
          f"bf16={cfg.bf16} (bf16 units: {'yes' if units else 'no'}) threads={args.threads} "
          f"batch model={cfg.latent.batch_size} sac={cfg.sac.batch_size}", file=sys.stderr)

    def timed(fn, batch) -> tuple[float, float]:
        start, cpu_start = time.perf_counter(), time.process_time()
        fn(batch)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - start, time.process_time() - cpu_start

    parts = {"model": agent.update_model, "sac": agent.update_sac,
             "alignment": lambda b: agent.update_alignment(b, model_batch)}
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
        "bf16": cfg.bf16, "bf16_units": units, "threads": args.threads, "iters": args.iters,
        "critic_grad_to_encoder": args.critic_grad_to_encoder,
        "model_batch": cfg.latent.batch_size,
        "sac_batch": cfg.sac.batch_size,
        "overrides": list(args.overrides),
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
        result["reference_measured"] = REFERENCE_MEASURED

    print(f"{'part':<10} {'wall (s)':>10} {'cpu (s)':>10} {'reference (s)':>14}")
    for name in [*parts, "iteration"]:
        ref_text = f"{ref[name]:.2f}" if ref else "-"
        print(f"{name:<10} {result[f'{name}_s']:>10.3f} {result[f'{name}_cpu_s']:>10.3f} "
              f"{ref_text:>14}")
    if ref is not None:
        print(f"reference: the VTT code, 2 threads, measured {REFERENCE_MEASURED}: not this "
              f"machine, so no ratio is given (time both here to compare)")
    if args.roofline:
        result |= roofline(args, parts, batches, result, device)
    if args.json:
        print(json.dumps(result))
    return 0


def roofline(args: argparse.Namespace, parts: dict, batches: dict, timings: dict,
             device) -> dict:
    """The roofline fields (see the module docstring); prints its tables."""
    from bench import _roofline as rl
    from bench.matmul import load_peak, measure, time_matmul

    names = list(parts)
    out: dict = {}
    counts = {}
    precision = "bf16" if timings["bf16"] else "fp32"
    for name in names:
        counts[name] = rl.count_step(parts[name], batches[name])
        print(f"counted {name}: {counts[name]['gflop']:.1f} GFLOP", file=sys.stderr, flush=True)
    if args.peak_json:
        saved = load_peak(args.peak_json)
        peak = saved["peak_gflop_per_s"]
        out["peak_source"] = args.peak_json
        out["peak_threads"] = saved.get("threads")
    else:
        square = (4096, 8192) if device.type == "cuda" else (1024, 2048)
        peak = measure(str(device), (precision,), square, None, 0.2)["peak_gflop_per_s"]
        out["peak_source"] = f"measured: square {square}"
    if precision not in peak:
        raise SystemExit(f"bench learner: {args.peak_json} holds no {precision} peak "
                         f"(it has {sorted(peak)})")
    out["peak_gflop_per_s"] = peak
    out["peak_precision"] = precision

    # Time the largest shapes of every step, each once.
    wanted: dict[tuple, dict] = {}
    for name in names:
        for s in rl.top_shapes(counts[name]["matmul_shapes"]):
            wanted.setdefault(rl.shape_key(s), s)
    throughput = {}
    for key, s in wanted.items():
        r = time_matmul(s["m"], s["k"], s["n"], s["dtype"], str(device), batch=s["batch"],
                        layout=s["layout"], min_time=args.shape_min_time)
        throughput[key] = r["gflop_per_s"]

    total_gflop = 0.0
    total_bound = 0.0
    for name in names:
        c = counts[name]
        seconds = timings[f"{name}_s"]
        total_gflop += c["gflop"]
        out[f"{name}_gflop"] = c["gflop"]
        out[f"{name}_gflop_by_class"] = c["gflop_by_class"]
        out[f"{name}_gflop_per_s"] = c["gflop"] / seconds
        out[f"{name}_fraction_of_peak"] = c["gflop"] / seconds / peak[precision]
        bound = rl.matmul_bound(c["matmul_shapes"], throughput)
        out[f"{name}_matmul_bound_s"] = bound["seconds"]
        out[f"{name}_matmul_bound_share"] = (None if bound["seconds"] is None
                                             else bound["seconds"] / seconds)
        out[f"{name}_matmul_shape_gflop_per_s"] = bound["gflop_per_s"]
        out[f"{name}_top_shapes"] = [
            {**s, "measured_gflop_per_s": throughput.get(rl.shape_key(s))}
            for s in c["matmul_shapes"][:6]
        ]
        total_bound += bound["seconds"] or 0.0
    it = timings["iteration_s"]
    out["iteration_gflop"] = total_gflop
    out["iteration_gflop_per_s"] = total_gflop / it
    out["iteration_fraction_of_peak"] = total_gflop / it / peak[precision]
    out["iteration_matmul_bound_s"] = total_bound
    out["iteration_matmul_bound_share"] = total_bound / it

    peaks = ", ".join(f"{dt} {v:.0f}" for dt, v in sorted(peak.items()))
    print(f"\nroofline ({precision}; peak {peaks} GFLOP/s on {device}, "
          f"{args.threads} thread(s))")
    print(f"{'part':<10} {'GFLOP':>9} {'matmul':>7} {'conv':>6} {'attn':>6} {'GFLOP/s':>9} "
          f"{'of peak':>8} {'mm bound s':>11} {'mm share':>9}")
    for name in [*names, "iteration"]:
        by = (counts[name]["gflop_by_class"] if name in counts else
              {k: sum(counts[n]["gflop_by_class"][k] for n in names)
               for k in ("matmul", "conv", "attention", "other")})
        gflop = out[f"{name}_gflop"]
        share = {k: (v / gflop if gflop else 0.0) for k, v in by.items()}
        bound = out[f"{name}_matmul_bound_s"]
        print(f"{name:<10} {gflop:>9.1f} {share['matmul']:>7.0%} {share['conv']:>6.0%} "
              f"{share['attention']:>6.0%} {out[f'{name}_gflop_per_s']:>9.1f} "
              f"{out[f'{name}_fraction_of_peak']:>8.1%} "
              f"{(bound if bound is not None else float('nan')):>11.3f} "
              f"{out[f'{name}_matmul_bound_share'] or 0.0:>9.0%}")

    if args.profile_iters > 0:
        breakdown = {name: {b: 0.0 for b in rl.BUCKETS} for name in names}
        walls = dict.fromkeys(names, 0.0)
        timeline = ""
        for _ in range(args.profile_iters):
            for name in names:
                p = rl.profile_step(parts[name], batches[name], device)
                timeline = p["timeline"]
                walls[name] += p["wall_s"] / args.profile_iters
                for b, v in p["buckets_s"].items():
                    breakdown[name][b] += v / args.profile_iters
        breakdown["iteration"] = {b: sum(breakdown[n][b] for n in names) for b in rl.BUCKETS}
        walls["iteration"] = sum(walls[n] for n in names)
        out["breakdown_s"] = breakdown
        out["breakdown_share"] = {
            n: {b: (v / walls[n] if walls[n] else 0.0) for b, v in bk.items()}
            for n, bk in breakdown.items()}
        out["profiled_wall_s"] = walls
        out["breakdown_timeline"] = timeline
        print(f"\nwhere the time goes (torch.profiler, {timeline}; share of the profiled "
              f"wall time, {args.profile_iters} call(s) per part)")
        print(f"{'part':<10} {'wall s':>7} " + " ".join(f"{b[:9]:>9}" for b in rl.BUCKETS))
        for n in [*names, "iteration"]:
            print(f"{n:<10} {walls[n]:>7.3f} "
                  + " ".join(f"{out['breakdown_share'][n][b]:>9.1%}" for b in rl.BUCKETS))
    return out
