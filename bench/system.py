"""`vtt bench system`: replay, learner and K actor processes on loopback; report the flow.

    vtt bench system --actors 2 --seconds 60 --json

Starts a Zenoh router (`vtt router`), `vtt replay`, `vtt learner` (cpu preset, or a
smaller net with --tiny) and K `vtt actor` processes, all as separate OS processes talking over
127.0.0.1, lets them run for `--seconds` after the first weights reach the actors, and reports
from their /metrics endpoints: env steps/s (all actors), learner updates/s, weight versions
received by each actor and their policy lag. The last stdout line is one JSON object.

The processes are started and scraped by `services.launch.cluster.Cluster`.
"""

from __future__ import annotations

import argparse
import json
import re

from services.errors import UserError

COMMAND = ("bench", "system")
HELP = "replay + learner + K actor processes on loopback: env steps/s, updates/s, policy lag"

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--actors", type=int, default=2, help="actor processes K")
    p.add_argument("--num-envs", type=int, default=1, help="envs per actor")
    p.add_argument("--seconds", type=float, default=60.0, help="measured seconds")
    p.add_argument("--task", default="reach")
    p.add_argument("--tiny", action="store_true", help="a smaller net than the cpu preset")
    p.add_argument("--publish-every", type=int, default=2)
    p.add_argument("--workdir", default=None, help="logs and run folder (default: a temp dir)")
    p.add_argument("--json", action="store_true", help="end with one JSON line")


def run(args: argparse.Namespace) -> int:
    import sys
    import tempfile
    import time

    from services.launch.cluster import Cluster  # its imports stay out of `vtt --help`

    if args.actors < 1 or args.seconds <= 0:
        raise UserError("--actors >= 1 and --seconds > 0 required")
    workdir = args.workdir or tempfile.mkdtemp(prefix="vtt-bench-system-")
    cluster = Cluster(workdir, run="bench", task=args.task,
                      agent_args=["--preset", "tiny"] if args.tiny else [])
    actors = [f"actor-{i}" for i in range(args.actors)]
    try:
        cluster.start_router()
        time.sleep(1.0)
        cluster.start_replay("--capacity-steps", "20000")
        cluster.start_learner("--min-steps", "200", "--pretrain", "5", "--steps", "100000000",
                              "--publish-every", str(args.publish_every), "--eval-every", "0",
                              "--checkpoint-every", "100000")
        for i, a in enumerate(actors):
            cluster.start_actor(a, "--num-envs", str(args.num_envs), "--seed", str(i))
        cluster.wait_for(lambda: all(cluster.total(cluster.scrape(a), "vtt_actor_weights_received_total") >= 1
                                     for a in actors), 600, "first weights at every actor")
        t0 = time.monotonic()
        start = {a: cluster.scrape(a) for a in actors}
        start_l = cluster.scrape("learner")
        time.sleep(args.seconds)
        dt = time.monotonic() - t0
        end = {a: cluster.scrape(a) for a in actors}
        end_l = cluster.scrape("learner")
        replay = cluster.scrape("replay")
    finally:
        cluster.stop()

    def by_label(metrics, name, label):
        out = {}
        for k, v in metrics.items():
            m = re.match(rf'{name}{{.*{label}="([^"]*)"', k)
            if m and v:
                out[m.group(1)] = out.get(m.group(1), 0) + int(v)
        return out

    def delta(a, name):
        return cluster.total(end[a], name) - cluster.total(start[a], name)

    steps = sum(delta(a, "vtt_actor_env_steps_total") for a in actors)
    updates = (cluster.total(end_l, "vtt_learner_step")
               - cluster.total(start_l, "vtt_learner_step"))
    result = {
        "actors": args.actors,
        "num_envs": args.num_envs,
        "seconds": round(dt, 1),
        "net": "tiny" if args.tiny else "cpu",
        "env_steps_per_s": round(steps / dt, 1),
        "updates_per_s": round(updates / dt, 2),
        "weights_version_learner": int(cluster.total(end_l, "vtt_learner_weights_version")),
        "versions_received": {a: int(cluster.total(end[a], "vtt_actor_weights_received_total"))
                              for a in actors},
        "policy_lag": {a: int(cluster.total(end[a], "vtt_actor_policy_lag_version"))
                       for a in actors},
        "resends": int(sum(cluster.total(end[a], "vtt_actor_resends_total") for a in actors)),
        "replay_steps_inserted": int(cluster.total(replay, "vtt_replay_steps_inserted_total")),
        "replay_rejected": int(cluster.total(replay, "vtt_replay_rejected_total")),
        "replay_rejected_by_reason": by_label(replay, "vtt_replay_rejected_total", "reason"),
        "workdir": str(workdir),
    }
    print(f"system: {result['env_steps_per_s']} env steps/s over {args.actors} actors, "
          f"{result['updates_per_s']} updates/s, versions {result['versions_received']}, "
          f"lag {result['policy_lag']}", file=sys.stderr)
    if args.json:
        print(json.dumps(result), flush=True)
    return 0
