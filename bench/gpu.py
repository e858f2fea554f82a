"""`vtt bench gpu`: the GPU check, one prepared run of stages that each have their own timeout.

    vtt bench gpu --out "$OUT" --json                 # on the device machine (16 cores, 1 GPU)
    bench/gpu_check.sh                                # the same, with the defaults below
    vtt bench gpu --device cpu --tiny --actors 2 --train-seconds 10   # its non-CUDA parts

Stages, in order (`--stages` picks some), each a child process group killed at its timeout
(and never past the `--budget-s` left), so one failure does not eat the budget:

1. `matmul`: `vtt bench matmul` on the device: the fp32 and bf16 peaks (the roofline ceiling);
2. `learner_fp32`, `learner_bf16`: `vtt bench learner` at `--preset` (paper) on the device,
   iterations/s with the roofline fields against that peak (`--peak-json` of stage 1);
3. `policy_fp32`, `policy_bf16`: `vtt bench policy` on the device (one env);
4. `train`: a short distributed training (`--task`, pushing): a Zenoh router, `vtt replay`,
   `vtt learner --device` and `--actors` CPU `vtt actor` processes (`services.launch.cluster.Cluster`);
   after the first weights reach every actor, `--train-seconds` are measured from the
   processes' /metrics: env steps/s (all actors), learner updates/s and SLAC iterations/s.

Everything goes to `--out` (default `$OUT`, else a new `gpu-check-<time>` folder): each
stage's log and JSON, and `summary.json`; the last stdout line is the summary as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys

from services.errors import UserError

COMMAND = ("bench", "gpu")
HELP = "the GPU check: matmul peak, learner it/s fp32 + bf16, policy step, a short training"

STAGES = ("matmul", "learner_fp32", "learner_bf16", "policy_fp32", "policy_bf16", "train")
# Seconds per stage (capped by what is left of --budget-s).
TIMEOUTS = {"matmul": 60, "learner_fp32": 120, "learner_bf16": 100, "policy_fp32": 45,
            "policy_bf16": 45, "train": 200}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="cuda", help="the learner's device (cuda, cpu)")
    p.add_argument("--out", default=None, help="output folder (default: $OUT, else a new one)")
    p.add_argument("--budget-s", type=float, default=570.0, help="seconds for all stages")
    p.add_argument("--stages", default=",".join(STAGES), help=f"comma-separated, of {STAGES}")
    p.add_argument("--preset", default="paper", help="preset of the learner and policy benches")
    p.add_argument("--iters", type=int, default=5, help="timed learner iterations")
    p.add_argument("--warmup", type=int, default=2, help="untimed learner iterations")
    p.add_argument("--threads", type=int, default=4, help="torch threads of the benches")
    p.add_argument("--policy-steps", type=int, default=100)
    p.add_argument("--task", default="pushing", help="task of the short training")
    p.add_argument("--train-preset", default="paper", help="preset of the short training")
    p.add_argument("--actors", type=int, default=12, help="CPU actor processes")
    p.add_argument("--learner-threads", type=int, default=4, help="torch threads of the learner")
    p.add_argument("--train-seconds", type=float, default=60.0, help="measured seconds")
    p.add_argument("--train-min-steps", type=int, default=500,
                   help="env steps of random collection before the learner starts")
    p.add_argument("--train-pretrain", type=int, default=20, help="model pre-training updates")
    p.add_argument("--train-bf16", action=argparse.BooleanOptionalAction, default=True,
                   help="bf16 autocast in the training's learner (default on)")
    p.add_argument("--actor-bf16", action=argparse.BooleanOptionalAction, default=None,
                   help="bf16 weights in the actors' CPU policy (default: the actors' own, on "
                        "where their CPU has AMX or avx512_bf16; without them a CPU runs bf16 "
                        "matmuls slower than fp32)")
    p.add_argument("--tiny", action="store_true",
                   help="a tiny network everywhere (tests of the script on the CPU)")
    p.add_argument("--json", action="store_true", help="end with the summary as one JSON line")


# ---------------------------------------------------------------------------- stage running
def _last_json(text: str) -> dict | None:
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return None


def run_stage(name: str, argv: list[str], out, timeout: float) -> dict:
    """Run argv in its own process group; kill the group at `timeout`. Its stdout and stderr
    go to `<out>/<name>.log`, its last JSON line to `<out>/<name>.json`."""
    import os
    import signal
    import subprocess
    import time

    log_path = out / f"{name}.log"
    start = time.monotonic()
    timed_out = False
    with open(log_path, "wb") as log:
        log.write((" ".join(argv) + "\n").encode())
        log.flush()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=log, start_new_session=True,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))
        try:
            stdout, _ = proc.communicate(timeout=max(1.0, timeout))
        except subprocess.TimeoutExpired:
            timed_out = True
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    stdout, _ = proc.communicate(timeout=10)
                    break
                except subprocess.TimeoutExpired:
                    continue
            else:
                stdout = b""
        log.write(b"\n--- stdout ---\n" + (stdout or b""))
    text = (stdout or b"").decode(errors="replace")
    result = _last_json(text)
    if result is not None:
        (out / f"{name}.json").write_text(json.dumps(result, indent=1) + "\n")
    return {"stage": name, "rc": proc.returncode, "timed_out": timed_out,
            "seconds": round(time.monotonic() - start, 1), "result": result,
            "log": str(log_path)}


def _vtt(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def stage_argv(name: str, args: argparse.Namespace, out) -> list[str]:
    dev, threads = args.device, str(args.threads)
    preset = "tiny" if args.tiny else args.preset  # tiny: tests of the script on the CPU
    if name == "matmul":
        extra = ["--square", "256,512", "--min-time", "0.05", "--preset", "cpu"] if args.tiny else [
            "--preset", args.preset]
        return _vtt("bench", "matmul", "--device", dev, "--threads", threads, *extra, "--json")
    if name.startswith("learner_"):
        argv = _vtt("bench", "learner", "--preset", preset, "--device", dev,
                    "--threads", threads, "--iters", str(args.iters), "--warmup",
                    str(args.warmup), "--json")
        if (out / "matmul.json").exists():
            argv += ["--peak-json", str(out / "matmul.json")]
        if args.tiny:
            argv += ["--shape-min-time", "0.02"]
        return argv + (["--bf16"] if name.endswith("bf16") else [])
    if name.startswith("policy_"):
        argv = _vtt("bench", "policy", "--preset", preset, "--device", dev,
                    "--threads", threads, "--steps", str(args.policy_steps), "--json")
        return argv + (["--bf16"] if name.endswith("bf16") else [])
    if name == "train":
        cfg = {"device": dev, "task": args.task, "preset": args.train_preset,
               "actors": args.actors, "learner_threads": args.learner_threads,
               "seconds": args.train_seconds, "bf16": args.train_bf16,
               "actor_bf16": args.actor_bf16, "tiny": args.tiny,
               "min_steps": args.train_min_steps, "pretrain": args.train_pretrain,
               "workdir": str(out / "train"), "deadline_s": TIMEOUTS["train"]}
        return [sys.executable, "-m", "bench.gpu", "train", json.dumps(cfg)]
    raise ValueError(f"unknown stage {name!r}; stages: {STAGES}")


# ---------------------------------------------------------------------------- the training
def train(cfg: dict) -> dict:
    """Router, replay, a learner on cfg['device'], cfg['actors'] CPU actors; the flow over
    cfg['seconds'] once every actor has weights. Every process is stopped at the end."""
    import time

    from services.launch.cluster import Cluster

    t0 = time.monotonic()
    deadline = t0 + float(cfg.get("deadline_s", 200)) - 15.0  # leave time to stop
    agent_args = ["--preset", "tiny" if cfg["tiny"] else cfg["preset"]]
    cluster = Cluster(cfg["workdir"], run="gpucheck", task=cfg["task"], agent_args=agent_args)
    actors = [f"actor-{i}" for i in range(cfg["actors"])]
    phases: dict[str, float] = {}
    try:
        cluster.start_router()
        time.sleep(1.0)
        cluster.start_replay("--capacity-steps", "50000")
        cluster.start_learner("--device", cfg["device"], "--threads", str(cfg["learner_threads"]),
                              *(["--bf16"] if cfg["bf16"] else []),
                              "--min-steps", str(cfg.get("min_steps", 500)),
                              "--pretrain", str(cfg.get("pretrain", 20)), "--steps", "100000000",
                              "--publish-every", "5", "--eval-every", "0",
                              "--checkpoint-every", "1000000")
        for i, a in enumerate(actors):
            cluster.start_actor(a, "--seed", str(i), "--threads", "1", "--drain", "2",
                                *({True: ["--set", "bf16=true"], False: ["--set", "bf16=false"]}
                                  .get(cfg.get("actor_bf16"), [])))
        cluster.wait_for(
            lambda: all(cluster.total(cluster.scrape(a), "vtt_actor_weights_received_total") >= 1
                        for a in actors),
            max(1.0, deadline - time.monotonic() - cfg["seconds"]), "first weights at every actor")
        phases["to_first_weights_s"] = round(time.monotonic() - t0, 1)
        start = {a: cluster.scrape(a) for a in actors}
        start_l = cluster.scrape("learner")
        t1 = time.monotonic()
        time.sleep(max(1.0, min(cfg["seconds"], deadline - time.monotonic())))
        dt = time.monotonic() - t1
        end = {a: cluster.scrape(a) for a in actors}
        end_l = cluster.scrape("learner")
        alive = {n: cluster.alive(n) for n in ("replay", "learner", *actors)}
    finally:
        cluster.stop(timeout_s=15.0)  # all actors at once (each drains), then the rest

    def delta(m0, m1, name, label=None):
        def total(m):
            if label is None:
                return cluster.total(m, name)
            return sum(v for k, v in m.items() if k.startswith(name + "{") and label in k)
        return total(m1) - total(m0)

    steps = sum(delta(start[a], end[a], "vtt_actor_env_steps_total") for a in actors)
    updates = delta(start_l, end_l, "vtt_learner_step")
    iterations = delta(start_l, end_l, "vtt_learner_updates_total", 'kind="sac"')
    return {
        "device": cfg["device"], "task": cfg["task"], "preset": cfg["preset"],
        "bf16": cfg["bf16"], "actor_bf16": cfg.get("actor_bf16"), "tiny": cfg["tiny"],
        "actors": cfg["actors"],
        "learner_threads": cfg["learner_threads"], "seconds": round(dt, 1),
        "env_steps_per_s": round(steps / dt, 1),
        "updates_per_s": round(updates / dt, 2),
        "iterations_per_s": round(iterations / dt, 3),
        "env_steps_per_s_per_actor": round(steps / dt / max(1, cfg["actors"]), 1),
        "weights_version_learner": int(cluster.total(end_l, "vtt_learner_weights_version")),
        "policy_lag_max": max(int(cluster.total(end[a], "vtt_actor_policy_lag_version"))
                              for a in actors),
        "alive_at_end": alive, **phases, "workdir": cfg["workdir"],
    }


# ---------------------------------------------------------------------------- the command
def _headline(stage: str, r: dict | None) -> str:
    if not r:
        return "-"
    if stage == "matmul":
        p = r["peak_gflop_per_s"]
        return f"peak fp32 {p.get('fp32', 0):.0f}, bf16 {p.get('bf16', 0):.0f} GFLOP/s"
    if stage.startswith("learner_"):
        text = (f"{r['iterations_per_s']:.2f} it/s ({r['iteration_s']:.3f} s: model "
                f"{r['model_s']:.3f}, sac {r['sac_s']:.3f}, alignment {r['alignment_s']:.3f})")
        if "iteration_fraction_of_peak" in r:
            text += (f", {r['iteration_gflop_per_s']:.0f} GFLOP/s = "
                     f"{r['iteration_fraction_of_peak']:.1%} of the {r['peak_precision']} peak")
        return text
    if stage.startswith("policy_"):
        return f"{r['step_ms']:.2f} ms per step (re-encoding 8 frames {r['reencode_step_ms']:.2f})"
    if stage == "train":
        return (f"{r['env_steps_per_s']} env steps/s over {r['actors']} actors, "
                f"{r['updates_per_s']} updates/s ({r['iterations_per_s']} SLAC iterations/s)")
    return "-"


def run(args: argparse.Namespace) -> int:
    import os
    import time
    from pathlib import Path

    stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise UserError(f"unknown stages {unknown}; stages: {STAGES}")
    out = Path(args.out or os.environ.get("OUT") or time.strftime("gpu-check-%Y%m%d-%H%M%S"))
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    rows = []
    print(f"bench gpu: device={args.device} stages={stages} out={out} budget={args.budget_s:.0f}s",
          file=sys.stderr, flush=True)
    for name in stages:
        left = args.budget_s - (time.monotonic() - t0)
        if left < 10:
            rows.append({"stage": name, "rc": None, "timed_out": False, "seconds": 0.0,
                         "result": None, "skipped": "budget spent"})
            print(f"[{name}] skipped: budget spent", file=sys.stderr, flush=True)
            continue
        timeout = min(TIMEOUTS[name], left)
        print(f"[{name}] up to {timeout:.0f}s ...", file=sys.stderr, flush=True)
        row = run_stage(name, stage_argv(name, args, out), out, timeout)
        rows.append(row)
        status = "timed out" if row["timed_out"] else f"rc={row['rc']}"
        print(f"[{name}] {status} in {row['seconds']}s: {_headline(name, row['result'])}",
              file=sys.stderr, flush=True)
    summary = {"device": args.device, "out": str(out), "wall_s": round(time.monotonic() - t0, 1),
               "ok": all(r.get("rc") == 0 for r in rows),
               "stages": {r["stage"]: {k: v for k, v in r.items() if k != "stage"} for r in rows}}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"\nGPU check ({args.device}), {summary['wall_s']}s, outputs in {out}")
    for r in rows:
        status = ("skipped" if r.get("skipped") else "TIMEOUT" if r["timed_out"]
                  else "ok" if r["rc"] == 0 else f"rc={r['rc']}")
        print(f"  {r['stage']:<13} {status:<8} {_headline(r['stage'], r['result'])}")
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0 if summary["ok"] else 1


if __name__ == "__main__":  # python -m bench.gpu train '<json config>' (the train stage)
    if len(sys.argv) != 3 or sys.argv[1] != "train":
        sys.exit("usage: python -m bench.gpu train '<json config>'")
    print(json.dumps(train(json.loads(sys.argv[2]))), flush=True)
