"""`vtt bench transport`: StepChunks of real size from K publisher processes into a real
replay process over loopback TCP; acks, loss, duplicates; batch latency; what DROP loses.

Batch latency is a request's round trip (request -> arrays decoded on the requester), with
the mean time of each stage: replay gather (windows straight into the encoded message),
payload (copy into Zenoh shared memory or a ZBytes), reply (hand-off to Zenoh); requester
wait (request sent -> reply in hand: includes the replay's stages and the transfer), copy
(out of Zenoh), decode. `*_cpu` are that thread's CPU time; `cpu_ms_per_batch` the whole
processes' (Zenoh's threads included).

Each publisher behaves like an actor's outbox: at most `--window` unacked chunks in flight,
resend after `--resend-s`, done when every chunk is acked. The replay runs as its own
process (`python -m services.replay`). Figures are wall-clock on this machine: on a shared
or loaded machine they are lower bounds.
"""

from __future__ import annotations

import argparse
import json

COMMAND = ("bench", "transport")
HELP = "throughput/loss of chunks into the replay over loopback, batch latency, DROP loss"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=20_000, help="steps sent in total (all publishers)")
    p.add_argument("--actors", type=int, default=2, help="publisher processes")
    p.add_argument("--chunk-steps", type=int, default=16, help="steps per chunk (K)")
    p.add_argument("--window", type=int, default=64, help="unacked chunks in flight per publisher")
    p.add_argument("--resend-s", type=float, default=2.0, help="resend a chunk unacked this long")
    p.add_argument("--persist", action="store_true", help="replay writes and fsyncs a segment log")
    p.add_argument("--batches", type=int, default=10, help="sample requests timed per batch size")
    p.add_argument(
        "--drop-steps",
        type=int,
        default=8000,
        help="steps sent with CongestionControl.DROP (0: skip)",
    )
    p.add_argument("--timeout", type=float, default=300.0, help="give up after this many seconds")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def _publisher(
    idx, port, run, steps, chunk_steps, window, resend_s, congestion, ready, go, out, timeout
):
    """One actor-like publisher process; puts its counts on `out`."""
    import threading
    import time

    import zenoh

    from proto import Ack, keys
    from services.replay.synthetic import ChunkMaker
    from services.transport import ZenohConfig, open_session

    actor = f"bench{idx}-{congestion}"
    session = open_session(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"]))
    cc = zenoh.CongestionControl.BLOCK if congestion == "block" else zenoh.CongestionControl.DROP
    pub = session.declare_publisher(
        keys.chunks(run, actor), congestion_control=cc, reliability=zenoh.Reliability.RELIABLE
    )
    cond = threading.Condition()
    outbox: dict[int, tuple[float, bytes]] = {}
    counts = {"stored": 0, "duplicate": 0, "rejected": 0, "held": 0, "acks": 0}

    def on_ack(sample):
        a = Ack.decode(sample.payload.to_bytes(), run=run)
        with cond:
            counts["acks"] += 1
            counts[a.status] += 1
            if a.status == "held":  # the replay holds it: no resend for retry_after
                if a.chunk_seq in outbox:
                    outbox[a.chunk_seq] = (time.monotonic() + a.retry_after - resend_s,
                                           outbox[a.chunk_seq][1])
                return
            outbox.pop(a.chunk_seq, None)
            cond.notify_all()

    sub = session.declare_subscriber(keys.acks(run, actor), on_ack)
    mk = ChunkMaker(run, actor, action_dim=3, chunk_steps=chunk_steps, episode_steps=200, seed=idx)
    stream = mk.stream()
    first = next(stream)
    data = first.encode()
    deadline = time.monotonic() + 30
    while counts["acks"] == 0 and time.monotonic() < deadline:  # routes are up once acked
        pub.put(data)
        with cond:
            cond.wait(0.2)
    ready.set()
    go.wait(60)
    sent_steps, sent, resent = first.num_steps, 1, 0
    t0 = time.perf_counter()
    end = time.monotonic() + timeout
    if congestion == "drop":  # fire and forget, as fast as possible: what does DROP lose?
        while sent_steps < steps:
            c = next(stream)
            pub.put(c.encode())
            sent += 1
            sent_steps += c.num_steps
        time.sleep(3.0)
    else:
        while time.monotonic() < end:
            with cond:
                now = time.monotonic()
                for seq, (ts, payload) in list(outbox.items()):
                    if now - ts > resend_s:
                        pub.put(payload)
                        outbox[seq] = (now, payload)
                        resent += 1
                if sent_steps >= steps and not outbox:
                    break
                if len(outbox) >= window or sent_steps >= steps:
                    cond.wait(0.05)
                    continue
            c = next(stream)
            payload = c.encode()
            with cond:
                outbox[c.chunk_seq] = (time.monotonic(), payload)
            pub.put(payload)
            sent += 1
            sent_steps += c.num_steps
    elapsed = time.perf_counter() - t0
    with cond:
        res = dict(
            counts,
            sent=sent,
            sent_steps=sent_steps,
            resent=resent,
            unacked=len(outbox),
            elapsed=elapsed,
        )
    sub.undeclare()
    pub.undeclare()
    session.close()
    out.put(res)


def _run_publishers(port, run, n, steps, args, congestion):
    import multiprocessing as mp
    import time

    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    go = ctx.Event()
    readies, procs = [], []
    for i in range(n):
        ready = ctx.Event()
        p = ctx.Process(
            target=_publisher,
            args=(
                i,
                port,
                run,
                steps // n,
                args.chunk_steps,
                args.window,
                args.resend_s,
                congestion,
                ready,
                go,
                out,
                args.timeout,
            ),
        )
        p.start()
        readies.append(ready)
        procs.append(p)
    for r in readies:
        if not r.wait(120):
            raise RuntimeError("a publisher process did not connect to the replay")
    t0 = time.perf_counter()
    go.set()
    results = [out.get(timeout=args.timeout + 60) for _ in procs]
    wall = time.perf_counter() - t0
    for p in procs:
        p.join(30)
    return results, wall


def _cpu_seconds(pid: int) -> float | None:
    """User+system CPU seconds of process `pid` so far (Linux /proc), None elsewhere."""
    import os

    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _per_batch(after, before, n: int) -> float | None:
    return None if after is None or before is None else round(1000 * (after - before) / n, 1)


def _stages(srv0: dict, srv1: dict, cli0: dict, cli1: dict) -> dict:
    """Mean milliseconds per batch of each stage, replay side (status counters) and
    requester side (ReplayClient.timing), between two snapshots."""
    nb = max(srv1["batches_served"] - srv0["batches_served"], 1)
    nc = max(cli1["batches"] - cli0["batches"], 1)
    out = {
        f"replay_{k}": round(1000 * (srv1[f"sample_{k}_s"] - srv0[f"sample_{k}_s"]) / nb, 1)
        for k in ("gather", "gather_cpu", "payload", "payload_cpu", "reply")
    }
    out["replay_shm_share"] = round((srv1["batches_shm"] - srv0["batches_shm"]) / nb, 2)
    for k in ("wait", "copy", "copy_cpu", "decode", "decode_cpu"):
        out[f"requester_{k}"] = round(1000 * (cli1[k] - cli0[k]) / nc, 1)
    return out


def run(args: argparse.Namespace) -> int:
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path
    from tempfile import TemporaryDirectory

    import numpy as np
    import zenoh

    from proto import SampleRequest, keys
    from services.launch.ports import free_port
    from services.replay.client import ReplayClient, ReplayUnavailable
    from services.transport import ZenohConfig, open_session

    run_id = "bench"
    port = free_port()
    root = Path(__file__).resolve().parents[1]
    tmp = TemporaryDirectory()
    cap = max(args.steps + args.drop_steps + 2000, 10_000)
    cmd = [
        sys.executable,
        "-m",
        "services.replay",
        "--run",
        run_id,
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--capacity-steps",
        str(cap),
        "--action-dim",
        "3",
        "--sample-threads",
        "2",
    ]
    if args.persist:
        cmd += ["--data-dir", tmp.name]
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    replay = subprocess.Popen(
        cmd, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    session = None
    try:
        session = open_session(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"]))
        client = ReplayClient(session, run_id, slack_s=30.0)
        deadline = time.monotonic() + 60
        while True:
            try:
                client.status(timeout=1.0)
                break
            except ReplayUnavailable:
                if time.monotonic() > deadline or replay.poll() is not None:
                    raise RuntimeError("the replay process did not start") from None
                time.sleep(0.2)
        print(
            f"replay up on port {port}; {args.actors} publishers x {args.steps // args.actors} steps",
            file=sys.stderr,
        )
        results, wall = _run_publishers(port, run_id, args.actors, args.steps, args, "block")
        status = client.status()
        sent_steps = sum(r["sent_steps"] for r in results)
        total_chunks = sum(r["sent"] for r in results)
        acked_chunks = sum(r["stored"] + r["duplicate"] for r in results)
        lost = sum(r["unacked"] for r in results)
        out = {
            "steps": sent_steps,
            "actors": args.actors,
            "chunk_steps": args.chunk_steps,
            "persist": args.persist,
            "wall_s": round(wall, 3),
            "ingested_steps_per_s": round(status["steps_inserted"] / wall, 1),
            "acked_steps_per_s": round(sent_steps / wall, 1) if lost == 0 else None,
            "chunks": total_chunks,
            "chunks_acked": acked_chunks,
            "lost_chunks": lost,
            "resent_chunks": sum(r["resent"] for r in results),
            "duplicate_acks": sum(r["duplicate"] for r in results),
            "duplicated_steps": status["steps_inserted"] - sent_steps if lost == 0 else None,
            "stored_steps": status["steps_inserted"],
        }
        out["sample"] = {}
        for b in (32, 256):
            client.sample("sac", b, timeout=5.0)  # warm-up
            lat = []
            srv0, cli0 = client.status(), dict(client.timing)
            cpu0 = _cpu_seconds(replay.pid), time.process_time()
            t0 = time.perf_counter()
            for _ in range(args.batches):
                t = time.perf_counter()
                batch = client.sample("sac", b, timeout=5.0)
                assert batch["rgb"].shape[0] == b
                lat.append(time.perf_counter() - t)
            total = time.perf_counter() - t0
            cpu1 = _cpu_seconds(replay.pid), time.process_time()
            out["sample"][str(b)] = {
                "batches_per_s": round(args.batches / total, 2),
                "p50_ms": round(1000 * float(np.median(lat)), 1),
                "p95_ms": round(1000 * float(np.percentile(lat, 95)), 1),
                "mb": round(batch["rgb"].nbytes / 2**20, 1),
                "stages_ms": _stages(srv0, client.status(), cli0, client.timing),
                "cpu_ms_per_batch": {
                    "replay_process": _per_batch(cpu1[0], cpu0[0], args.batches),
                    "requester_process": _per_batch(cpu1[1], cpu0[1], args.batches),
                },
            }
        if args.drop_steps > 0:
            before = client.status()["steps_inserted"]
            dres, dwall = _run_publishers(port, run_id, 1, args.drop_steps, args, "drop")
            d = dres[0]
            after = client.status()["steps_inserted"]
            got = 0
            for _ in range(
                3
            ):  # one 256-window batch asked for with DROP (reply QoS follows the query)
                req = SampleRequest(run_id, "sac", 256, 5.0, 1)
                for reply in session.get(
                    keys.sample(run_id),
                    payload=req.encode(),
                    timeout=20.0,
                    congestion_control=zenoh.CongestionControl.DROP,
                ):
                    got += reply.ok is not None
            out["drop"] = {
                "chunks_sent": d["sent"],
                "chunks_acked": d["stored"] + d["duplicate"],
                "chunks_lost": d["sent"] - d["stored"] - d["duplicate"],
                "steps_stored": after - before,
                "send_steps_per_s": round(d["sent_steps"] / max(d["elapsed"] - 3.0, 1e-9), 1),
                "batch256_replies_received_of_3": got,
            }
        s256 = out["sample"]["256"]["p50_ms"]
        out["targets"] = {
            "ingest_5000_steps_per_s": out["ingested_steps_per_s"] >= 5000,
            "zero_lost": lost == 0,
            "zero_duplicated": out["duplicated_steps"] == 0,
            "batch256_under_50ms": s256 < 50.0,
        }
    finally:
        if session is not None:
            session.close()
        replay.terminate()
        try:
            replay.wait(15)
        except subprocess.TimeoutExpired:
            replay.kill()
        tmp.cleanup()
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=2))
    return 0
