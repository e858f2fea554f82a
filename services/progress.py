"""What the service processes say while they run: one progress line per role every few
seconds (the same fields `vtt local` prints), and warnings when a peer goes silent.

`Silence` tracks the last time a peer was heard from (an actor's acks from the replay, a
learner's status answers from the replay) and logs once when the silence passes its limit,
again every limit while it lasts, and once when the peer is heard again. `PeerLog` logs
liveliness tokens appearing and disappearing (actors joining and leaving a run).
`parse_line` reads a progress line back (what `vtt up` aggregates from its processes);
`status_fields` flattens a role's summary into the scalar fields of its Status answer (what
`vtt status` asks for).
"""

from __future__ import annotations

import logging
import math
import re
import sys
import threading
import time
from collections.abc import Callable

LOSS_LABELS = (("model/total", "model"), ("sac/critic", "critic"), ("sac/actor", "actor"),
               ("alignment/align", "align"))


class Silence:
    """Warns through `log` when `heard()` was not called for `after_s` seconds while
    `check(pending=True)` is being called; `what` completes "no ... for N s"."""

    def __init__(self, what: str, after_s: float, log: logging.Logger, hint: str = "",
                 clock: Callable[[], float] = time.monotonic):
        if after_s <= 0:
            raise ValueError(f"the silence limit must be > 0 s, got {after_s}")
        self.what, self.after_s, self.log, self.hint, self.clock = what, after_s, log, hint, clock
        self.last = clock()
        self.warned_at: float | None = None
        self.warnings = 0

    def heard(self) -> None:
        now = self.clock()
        if self.warned_at is not None:
            self.log.warning("%s again after %.0f s of silence", self.what, now - self.last)
        self.last, self.warned_at = now, None

    def silent_s(self) -> float:
        """Seconds of silence while warned (past `after_s`); 0 while heard in time."""
        return 0.0 if self.warned_at is None else self.clock() - self.last

    def check(self, pending: bool = True, detail: str = "") -> bool:
        """True (and a warning, once per `after_s`) while silent too long with something
        pending; with nothing pending the silence is expected and the clock restarts."""
        now = self.clock()
        if not pending:
            if self.warned_at is None:
                self.last = now
            return False
        silent = now - self.last
        if silent < self.after_s:
            return False
        if self.warned_at is None or now - self.warned_at >= self.after_s:
            self.warned_at = now
            self.warnings += 1
            self.log.warning("no %s for %.0f s%s%s", self.what, silent,
                             f" ({detail})" if detail else "",
                             f": {self.hint}" if self.hint else "")
        return True


class PeerLog:
    """Logs peers' liveliness tokens appearing and disappearing, keeps the set alive."""

    def __init__(self, role: str, log: logging.Logger):
        self.role, self.log = role, log
        self.alive: set[str] = set()
        self._lock = threading.Lock()

    def update(self, key: str, present: bool) -> None:
        name = key.rsplit("/", 1)[-1]
        with self._lock:
            if present and name not in self.alive:
                self.alive.add(name)
                self.log.info("%s %s joined (%d alive)", self.role, name, len(self.alive))
            elif not present and name in self.alive:
                self.alive.discard(name)
                self.log.info("%s %s left (%d alive)", self.role, name, len(self.alive))

    def __len__(self) -> int:
        return len(self.alive)


class Rate:
    """Steps per second over the interval since the last call (the first: since `start`,
    a `clock()` time, default now)."""

    def __init__(self, start: float | None = None, clock: Callable[[], float] = time.monotonic):
        self.clock = clock
        self.t, self.count = (clock() if start is None else start), 0

    def __call__(self, count: int) -> float:
        now = self.clock()
        rate = (count - self.count) / max(now - self.t, 1e-9)
        self.t, self.count = now, count
        return rate


def _stamp(t0: float) -> str:
    return f"[{time.monotonic() - t0:6.0f}s]"


def loss_parts(losses: dict) -> list[str]:
    return [f"{label} {losses[key]:.3g}" for key, label in LOSS_LABELS if key in losses]


def learner_parts(learner, after_steps: tuple[str, ...] = (),
                  after_version: tuple[str, ...] = ()) -> list[str]:
    """The learner's fields after its phase (`learner.phase`); `vtt local` slots its actor's
    and replay's fields in with `after_steps` and `after_version`."""
    s = learner.summary()
    parts = [f"env_steps {learner.env_steps:>7d}", *after_steps,
             f"updates {s['updates']:>6d}", f"v{s['weights_version']}", *after_version]
    if s["eval_success"] is not None:
        parts.append(f"eval success {s['eval_success']:.2f} return {s['eval_return']:.1f}")
    return parts + loss_parts(s["losses"])


def actor_parts(actor, rate: Rate) -> list[str]:
    s = actor.summary()
    parts = [f"steps {s['env_steps']:>7d} ({rate(s['env_steps']):5.1f}/s)",
             f"episodes {s['episodes']}", f"v{s['policy_version']} (lag {s['policy_lag']})",
             f"outbox {s['outbox']}", f"acked {s['acked']}"]
    if s["success_mean20"] is not None:
        parts.append(f"success20 {s['success_mean20']:.2f} return20 {s['return_mean20']:.1f}")
    return parts


def replay_parts(server, rate: Rate) -> list[str]:
    f = server.status_fields()
    parts = [f"steps {f['steps']:>7d} (inserted {f['steps_inserted']}, "
             f"{rate(int(f['steps_inserted'])):5.1f}/s)",
             f"episodes {f['episodes']}", f"actors {f['actors_alive']}",
             f"batches {f['batches_served']}",
             f"limiter {f['limiter_samples']} samples / {f['limiter_inserts']} inserts"]
    if f["inserts_blocked"]:
        parts.append("inserts held")
    return parts


def learner_line(t0: float, learner) -> str:
    return " | ".join([f"{_stamp(t0)} learner", f"{learner.phase:8s}",
                       *learner_parts(learner)])


def actor_line(t0: float, actor, rate: Rate) -> str:
    return " | ".join([f"{_stamp(t0)} actor {actor.cfg.actor_id}", *actor_parts(actor, rate)])


def replay_line(t0: float, server, rate: Rate) -> str:
    return " | ".join([f"{_stamp(t0)} replay {server.cfg.replay_id}",
                       *replay_parts(server, rate)])


def local_line(t0: float, learner, actor, replay, rate: Rate | None = None) -> str:
    """`vtt local`'s line: the learner's, with its actor's and replay's fields slotted in;
    `rate` makes the actor's rate cover the interval since its last call (without it, the
    whole run)."""
    rate = rate or Rate(start=t0)
    parts = learner_parts(
        learner, after_steps=(f"actor {actor.steps:>7d} ({rate(actor.steps):5.1f}/s)",),
        after_version=(f"replay {replay.status_fields()['steps']}",))
    return " | ".join([f"{_stamp(t0)} {learner.phase:8s}", *parts])


def start_progress(line: Callable[[], str], every_s: float, stop: threading.Event,
                   out=sys.stderr, name: str = "progress") -> threading.Thread | None:
    """Print `line()` every `every_s` seconds until `stop` (none when every_s <= 0)."""
    if every_s <= 0:
        return None

    def main() -> None:
        while not stop.wait(every_s):
            try:
                print(line(), file=out, flush=True)
            except Exception as exc:  # a progress line must never end the process
                print(f"progress line failed: {exc!r}", file=out, flush=True)

    t = threading.Thread(target=main, name=name, daemon=True)
    t.start()
    return t


_HEAD = re.compile(r"^\[\s*(\d+)s\] (learner|actor|replay)(?: (\S+))?$")
_FIELD = re.compile(r"^([a-z_]+(?: [a-z_]+)?) +(-?[0-9][0-9.e+-]*)")
_VERSION = re.compile(r"^(v\d+)")


def parse_line(line: str) -> dict | None:
    """A progress line of `learner_line`, `actor_line` or `replay_line` as {"t", "role",
    "id", "phase" (the learner's), "fields": {name: first number as text, "version": "vN"}};
    None for any other line."""
    parts = [p.strip() for p in line.split(" | ")]
    head = _HEAD.match(parts[0])
    if head is None:
        return None
    out: dict = {"t": int(head.group(1)), "role": head.group(2), "id": head.group(3),
                 "fields": {}}
    rest = parts[1:]
    if out["role"] == "learner" and rest:
        out["phase"] = rest.pop(0)
    for part in rest:
        version = _VERSION.match(part)
        if version:
            out["fields"]["version"] = version.group(1)
            continue
        field = _FIELD.match(part)
        if field:
            out["fields"][field.group(1)] = field.group(2)
    return out


def status_fields(summary: dict, prefix: str = "") -> dict[str, int | float | str | bool]:
    """A summary as Status fields: nested maps flattened with ".", "/" in names as ".",
    None and non-scalar values left out (the wire allows scalars only)."""
    out: dict[str, int | float | str | bool] = {}
    for key, value in summary.items():
        name = f"{prefix}{key}".replace("/", ".")
        if isinstance(value, dict):
            out |= status_fields(value, f"{name}.")
        elif isinstance(value, bool | int | str) or (isinstance(value, float)
                                                     and math.isfinite(value)):
            out[name] = value
    return out
