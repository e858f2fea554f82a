"""Wire the roles: configs shared by local mode and the separate processes (Acme's builder).

The replay, learner and actor are the same objects in `vtt local` (one in-process Zenoh
session) and in `vtt replay` / `vtt learner` / `vtt actor` (a session each); this module holds
what both wirings must agree on:

- `agent_config(...)`: the AgentConfig a learner trains and an actor's policy loads (same
  preset, fusion and action size, or the weights do not fit);
- `CHUNK_STEPS`: the steps of a StepChunk unless an actor is told otherwise;
- `run_dir(...)`: `runs/<task>-<fusion>-<timestamp>/`;
- `zenoh_config(args)` and `add_zenoh_arguments(parser)`: the common command-line endpoints;
- `set_torch_threads(n)`: PyTorch's intra-op thread count, one setting for the whole process
  (local mode: 2 on 2 cores, shared by the learner's updates and the actor's small batched
  inference; a separate `vtt actor` process defaults to 1).

The command modules import this one when `vtt` starts (its argparse types), so torch, proto
(numpy) and the envs are imported inside the functions that need them: `vtt --help` stays
at ~40 ms instead of the ~0.3 s numpy alone takes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from services.errors import UserError
from vtt.config import PRESETS


def agent_config(preset_name: str = "cpu", fusion: str = "vtt", task: str = "reach",
                 device: str = "cpu", seed: int = 0, overrides: dict | None = None,
                 bf16: bool | str = "auto"):
    """The AgentConfig of a run: preset + fusion + the task's action size + `overrides`
    (nested, as `vtt.config.preset` takes them, e.g. {"sac": {"batch_size": 16}}).

    `bf16` (or `overrides["bf16"]`, which wins: `--set bf16=...`) is True / False or "auto",
    the default: the bf16 autocast on where `device` computes bf16 in hardware
    (`vtt.hardware.bf16_units`: a CPU with avx512_bf16 or AMX, a CUDA GPU with bf16), fp32
    elsewhere. The config holds the answer, so config.json says which precision ran."""
    from vtt.config import preset
    from vtt.envs import ACTION_DIMS
    from vtt.hardware import resolve_bf16

    if task not in ACTION_DIMS:
        raise UserError(f"unknown task {task!r}; known: {sorted(ACTION_DIMS)}")
    over = {k: (dict(v) if isinstance(v, dict) else v) for k, v in (overrides or {}).items()}
    if isinstance(over.get("fusion", {}), dict):  # else `preset` refuses the section
        over["fusion"] = {**over.get("fusion", {}), "name": fusion}
    try:
        bf16_device = _bf16_device(device)
    except ValueError as exc:
        raise UserError(f"--device: {exc}") from exc
    try:
        over["bf16"] = resolve_bf16(over.get("bf16", bf16), bf16_device)
        return preset(preset_name, **{"action_dim": ACTION_DIMS[task], "device": device,
                                      "seed": seed, **over})
    except ValueError as exc:
        raise UserError(f"--set: {exc}") from exc


def _bf16_device(device: str) -> str:
    """The device type whose bf16 units decide "auto": the agent's own resolution of `device`
    (`vtt.agent.resolve_device`, imported with torch only for a device other than the CPU)."""
    if device == "cpu":
        return device
    from vtt.agent import resolve_device

    return resolve_device(device).type


def parse_overrides(items: list[str] | None) -> dict:
    """["sac.batch_size=16", "fusion.depth=1"] -> {"sac": {"batch_size": 16}, ...}.

    Values are read as JSON (numbers, true/false, quoted strings), else kept as strings;
    `agent_config` checks each against its field's type."""
    out: dict = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise UserError(f"--set {item!r} must look like section.field=value, e.g. "
                            "sac.batch_size=16")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = out
        *path, last = key.split(".")
        for part in path:
            node = node.setdefault(part, {})
        node[last] = value
    return out


def identifier(value: str) -> str:
    """argparse type of a run, replay or actor id: what the wire's key expressions allow."""
    from proto.keys import valid_id
    from proto.limits import DEFAULT_LIMITS

    if not valid_id(value):
        raise argparse.ArgumentTypeError(
            f"must be 1..{DEFAULT_LIMITS.max_id_len} chars of [A-Za-z0-9_-], got {value!r}")
    return value


def bounded(kind: type, low: float, strict: bool):
    """An argparse type: `kind(value)`, at least `low` (above it when `strict`)."""
    def parse(value: str):
        try:
            number = kind(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"takes {kind.__name__}, got {value!r}") from None
        if number < low or (strict and number == low):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {low:g}, "
                                             f"got {value}")
        return number
    parse.__name__ = f"{kind.__name__} {'>' if strict else '>='} {low:g}"
    return parse


def metrics_port(value: str) -> int:
    """argparse type of --metrics-port: -1 (none), 0 (any free) or a TCP port."""
    port = bounded(int, -1, strict=False)(value)
    if port > 65535:
        raise argparse.ArgumentTypeError(f"must be a TCP port (<= 65535), 0 or -1, got {value}")
    return port


positive_int = bounded(int, 0, strict=True)  # argparse types: "must be > 0, got -3"
non_negative_int = bounded(int, 0, strict=False)
positive_float = bounded(float, 0, strict=True)
non_negative_float = bounded(float, 0, strict=False)


def repeated(flag: str, values) -> list[str]:
    """`flag` before each of `values`: ["--connect", "a", "--connect", "b"]."""
    return [a for v in values for a in (flag, v)]


def add_agent_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fusion", default="vtt", choices=("vtt", "concat", "poe", "mult"))
    p.add_argument("--preset", default="cpu", choices=tuple(PRESETS))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="agent config override, e.g. sac.batch_size=16 (repeatable); "
                        "network shapes must match between learner and actors")


def add_watch_arguments(p: argparse.ArgumentParser) -> None:
    """What a learning run leaves to watch it by: TensorBoard events and evaluation videos."""
    p.add_argument("--tensorboard", choices=("on", "off"), default="on",
                   help="TensorBoard events in the run folder (default on): losses, speed, "
                        "replay size, evaluations, a reconstruction, the eval videos")
    p.add_argument("--video-episodes", type=non_negative_int, default=2, metavar="K",
                   help="the first K episodes of every evaluation as mp4 in the run folder's "
                        "videos/ (default 2; 0: none)")


# K steps per StepChunk unless an actor is told otherwise: ActorConfig's and `vtt actor`'s
# default, and the insert size `vtt up`'s replay pacing assumes of its actors
CHUNK_STEPS = 16


def run_dir(task: str, fusion: str, root: str | Path = "runs") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(root) / f"{task}-{fusion}-{stamp}"
    n = 1
    while path.exists():
        n += 1
        path = Path(root) / f"{task}-{fusion}-{stamp}-{n}"
    return path


def latest_run_dir(task: str, fusion: str, root: str | Path = "runs") -> Path | None:
    runs = sorted(p for p in Path(root).glob(f"{task}-{fusion}-*") if p.is_dir())
    return runs[-1] if runs else None


def set_torch_threads(n: int) -> None:
    import torch

    torch.set_num_threads(max(1, int(n)))


def add_zenoh_arguments(p: argparse.ArgumentParser, metrics: bool = True) -> None:
    p.add_argument("--run", default="default", type=identifier,
                   help="run id ([A-Za-z0-9_-], <= 64 chars)")
    p.add_argument("--mode", default=None, choices=("peer", "client"),
                   help="Zenoh mode (default: client when --connect is given, else peer)")
    p.add_argument("--connect", action="append", default=[],
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=[],
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", default=None,
                   help="a zenoh JSON5 config file (the flags above override it)")
    if not metrics:
        return
    p.add_argument("--metrics-port", type=metrics_port, default=None,
                   help="Prometheus /metrics port (default: the role's, 9101 for the replay, "
                        "9102 for the learner and 9110 for an actor, or the next free one "
                        "above it; 0: any free; -1: none)")
    p.add_argument("--metrics-addr", default="127.0.0.1")


def zenoh_mode(mode: str | None, connect: list[str], listen: list[str]) -> str:
    """The Zenoh mode every role defaults to: client when it only connects, else peer."""
    return mode or ("client" if connect and not listen else "peer")


def zenoh_config(args: argparse.Namespace):
    from services.transport import ZenohConfig

    return ZenohConfig(mode=zenoh_mode(args.mode, args.connect, args.listen),
                       listen=list(args.listen), connect=list(args.connect),
                       scouting=bool(getattr(args, "scouting", False)),
                       config_file=args.zenoh_config)


def install_stop_signals():
    """A threading.Event set by SIGINT/SIGTERM (the current update finishes, then exit 0)."""
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop
