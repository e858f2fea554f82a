"""`vtt bench sampler`: milliseconds per training batch drawn from a filled SequenceStore.

Fills a store with random 84x84 frames (interleaved 200-step episodes from a few actors, in
chunks, as the replay service receives them), then times `WindowSampler.sample` and
`sample_misaligned` for the requested batch size and for 32 (the model batch). The reference
code's sampler took 86 ms for a 256-window batch on an earlier session's 2-core machine (printed
beside this run's figures as the peer's; no ratio: the machine kind changes between sessions).
"""

from __future__ import annotations

import argparse
import json
import time

from services.errors import UserError

COMMAND = ("bench", "sampler")
HELP = "time replay window sampling (ms per batch), beside the reference's figure"

# The reference's 256-window batch, measured on 2026-12-13 on that session's machine: printed
# as the peer's figure with where it was measured, never divided into this run's.
REFERENCE_MS_256 = 86.0
REFERENCE_MEASURED = "2026-12-13, on another session's 2-core machine"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--batch", type=int, default=256, help="windows per batch (also runs 32)")
    parser.add_argument("--steps", type=int, default=10_000, help="steps stored (store capacity)")
    parser.add_argument("--seq-len", type=int, default=8, help="S: windows of S+1 frames")
    parser.add_argument("--action-dim", type=int, default=3)
    parser.add_argument("--episode-steps", type=int, default=200)
    parser.add_argument("--actors", type=int, default=4, help="actors interleaving chunks")
    parser.add_argument("--chunk", type=int, default=25, help="steps per appended chunk")
    parser.add_argument("--iters", type=int, default=30, help="timed batches per measurement")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object last")


def _fill(store, args, rng) -> float:
    import numpy as np

    t0 = time.perf_counter()
    a_dim, k = args.action_dim, args.chunk
    # A pool of random frames reused across chunks (random data, generated once).
    pool = rng.integers(0, 256, (4 * k, 3, 84, 84), dtype=np.uint8)
    episodes = [0] * args.actors
    positions = [0] * args.actors
    written = 0
    while written < args.steps:
        for a in range(args.actors):
            key = (a, episodes[a])
            if positions[a] == 0:
                store.begin_episode(key, pool[0], np.zeros(6, np.float32), False)
            n = min(k, args.episode_steps - positions[a])
            off = int(rng.integers(0, 3 * k))
            term = np.zeros(n, bool)
            trunc = np.zeros(n, bool)
            if positions[a] + n == args.episode_steps:
                trunc[-1] = True
            store.append(
                key, pool[off : off + n], rng.normal(size=(n, 6)).astype(np.float32),
                rng.random(n) < 0.2, rng.uniform(-1, 1, (n, a_dim)).astype(np.float32),
                rng.normal(size=n).astype(np.float32), term, trunc,
            )
            positions[a] += n
            written += n
            if positions[a] == args.episode_steps:
                episodes[a] += 1
                positions[a] = 0
    return time.perf_counter() - t0


def _time_ms(fn, batch: int, iters: int) -> float:
    fn(batch)  # warm-up (first touches of output pages)
    t0 = time.perf_counter()
    for _ in range(iters):
        fn(batch)
    return (time.perf_counter() - t0) / iters * 1e3


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from vtt.replay import SequenceStore, WindowSampler

    if args.batch < 1 or args.iters < 1 or args.steps < args.seq_len:
        raise UserError("--batch and --iters must be >= 1 and --steps >= --seq-len")
    rng = np.random.default_rng(args.seed)
    store = SequenceStore(args.steps, args.action_dim, seq_len=args.seq_len)
    fill_s = _fill(store, args, rng)
    sampler = WindowSampler(store, args.seq_len, seed=args.seed)
    result = {
        "bench": "sampler",
        "steps_stored": store.num_steps,
        "episodes": store.num_episodes,
        "windows": store.num_windows,
        "store_nbytes": store.nbytes,
        "fill_s": round(fill_s, 3),
        "fill_steps_per_s": round(store.steps_inserted / fill_s, 1),
        "reference_ms_per_batch_256": REFERENCE_MS_256,
        "reference_measured": REFERENCE_MEASURED,
    }
    for b in sorted({args.batch, 32}, reverse=True):
        ms = _time_ms(sampler.sample, b, args.iters)
        result[f"ms_per_batch_{b}"] = round(ms, 3)
        result[f"ms_per_batch_{b}_misaligned"] = round(
            _time_ms(sampler.sample_misaligned, b, args.iters), 3
        )
        buffers = sampler.empty_batch(b)
        result[f"ms_per_batch_{b}_reused_buffers"] = round(
            _time_ms(lambda n, buf=buffers: sampler.sample(n, out=buf), b, args.iters), 3
        )
        print(f"batch {b}: {ms:.2f} ms fresh arrays, "
              f"{result[f'ms_per_batch_{b}_reused_buffers']:.2f} ms into reused buffers, "
              f"misaligned {result[f'ms_per_batch_{b}_misaligned']:.2f} ms")
    result["reference_ms_per_batch_256"] = REFERENCE_MS_256
    print(f"reference sampler: {REFERENCE_MS_256} ms per 256-window batch, measured on another "
          f"session's machine: the peer's figure, not a ratio")
    if args.json:
        print(json.dumps(result))
    return 0
