"""`vtt replay`: run the replay service as its own process (until SIGTERM/SIGINT)."""

from __future__ import annotations

import argparse

from services.builder import (
    identifier,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)
from services.errors import UserError, writable_dir

TAKES_CONFIG = True  # --config FILE.toml (services/commands/command_file.py)
COMMAND = ("replay",)
HELP = "run the replay service: ingest and ack chunks, persist them, serve batches"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from services.builder import add_zenoh_arguments

    add_zenoh_arguments(p)
    p.add_argument("--id", type=identifier, default="replay",
                   help="this replay's id (liveliness, status key)")
    p.add_argument("--scouting", action="store_true",
                   help="enable multicast/gossip scouting (off by default)")
    p.add_argument("--capacity-steps", type=positive_int, default=100_000,
                   help="steps kept in memory (FIFO eviction of whole episodes)")
    p.add_argument("--task", default=None,
                   help="the task whose chunks this replay stores (sets the action size; chunks "
                        "of another task are refused); this or --action-dim is required")
    p.add_argument("--action-dim", type=positive_int, default=None,
                   help="action size of the chunks stored (any task); this or --task is required")
    p.add_argument("--seq-len", type=positive_int, default=8, help="S: windows hold S+1 frames")
    p.add_argument("--data-dir", default=None,
                   help="persist chunks in append-only segment files here; reload on start")
    p.add_argument("--segment-mb", type=positive_float, default=64.0,
                   help="segment file size (MiB)")
    p.add_argument("--max-disk-mb", type=positive_float, default=None,
                   help="disk bound of the segment log (MiB); default 2x capacity")
    p.add_argument("--no-fsync", action="store_true", help="ack after the write, without fsync")
    p.add_argument("--min-size", type=non_negative_int, default=1,
                   help="steps inserted before any sample is served")
    p.add_argument("--samples-per-insert", type=non_negative_float, default=0.0,
                   help="windows sampled per step inserted (0: no ratio limit)")
    p.add_argument("--error-buffer", type=positive_float, default=None,
                   help="rate limiter tolerance, in windows")
    p.add_argument("--sample-threads", type=positive_int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--demos", default=None, metavar="DIR",
                   help="a demonstration set (vtt demos record) or a LeRobot dataset "
                        "(meta/info.json) in a table of its own")
    p.add_argument("--demo-ratio", type=non_negative_float, default=0.5,
                   help="fraction of every model and SAC batch drawn from --demos (RLPD: 0.5)")
    p.add_argument("--progress-every", type=non_negative_float, default=10.0,
                   help="seconds between progress lines on stderr (0: none)")
    p.add_argument(
        "--duration",
        type=non_negative_float,
        default=None,
        help="stop after this many seconds (default: run until signalled)",
    )


def config(args: argparse.Namespace):
    """The ReplayConfig these arguments describe (`argv` gives them back)."""
    from services.replay.config import MiB, ReplayConfig

    if args.task is None and args.action_dim is None:
        raise UserError("give --task or --action-dim (what the replay stores)")
    try:
        return ReplayConfig(
            run=args.run, replay_id=args.id, capacity_steps=args.capacity_steps,
            task=args.task, action_dim=args.action_dim,
            seq_len=args.seq_len, data_dir=args.data_dir,
            segment_bytes=int(args.segment_mb * MiB),
            max_disk_bytes=None if args.max_disk_mb is None else int(args.max_disk_mb * MiB),
            fsync=not args.no_fsync, min_size=args.min_size,
            samples_per_insert=args.samples_per_insert, error_buffer=args.error_buffer,
            sample_threads=args.sample_threads, seed=args.seed, demos=args.demos,
            demo_ratio=args.demo_ratio)
    except ValueError as exc:
        raise UserError(str(exc)) from exc


def argv(cfg, connect: list[str], progress_every_s: float = 10.0) -> list[str]:
    """`vtt replay`'s arguments for `cfg` (a ReplayConfig), connecting to `connect`: the inverse
    of `config`, for the fields this command exposes (tests/services/test_run_spec.py)."""
    from services.builder import repeated
    from services.replay.config import MiB

    out = ["replay", "--run", cfg.run, "--id", cfg.replay_id,
           *repeated("--connect", connect),
           "--capacity-steps", str(cfg.capacity_steps), "--seq-len", str(cfg.seq_len),
           "--segment-mb", repr(cfg.segment_bytes / MiB), "--min-size", str(cfg.min_size),
           "--samples-per-insert", repr(float(cfg.samples_per_insert)),
           "--sample-threads", str(cfg.sample_threads), "--seed", str(cfg.seed),
           "--progress-every", repr(float(progress_every_s))]
    out += ["--task", cfg.task] if cfg.task else ["--action-dim", str(cfg.action_dim)]
    if cfg.data_dir:
        out += ["--data-dir", cfg.data_dir]
    if cfg.max_disk_bytes is not None:
        out += ["--max-disk-mb", repr(cfg.max_disk_bytes / MiB)]
    if not cfg.fsync:
        out.append("--no-fsync")
    if cfg.error_buffer is not None:
        out += ["--error-buffer", repr(float(cfg.error_buffer))]
    if cfg.demos:
        out += ["--demos", cfg.demos, "--demo-ratio", repr(float(cfg.demo_ratio))]
    return out


def run(args: argparse.Namespace) -> int:
    import time

    from services.builder import zenoh_config
    from services.data.demos import DemoError
    from services.progress import Rate, replay_line
    from services.replay.server import ReplayServer
    from services.role import RoleProcess

    cfg = config(args)
    if args.data_dir:
        writable_dir(args.data_dir, "--data-dir")
    with RoleProcess("replay", zenoh_config(args)) as proc:
        try:
            server = ReplayServer(proc.session, cfg, proc.metrics)
        except DemoError as exc:  # --demos of another task, or not a readable set
            raise UserError(str(exc)) from exc
        proc.closes(server.close)
        server.start()
        t0, rate = time.monotonic(), Rate()
        proc.serve(args.metrics_port, args.metrics_addr,
                   f"replay ready run={cfg.run} id={cfg.replay_id} "
                   f"steps={server.status_fields()['steps']}",
                   lambda: replay_line(t0, server, rate), args.progress_every)
        proc.stop.wait(args.duration)
    return 0
