"""Opening Zenoh sessions from a small config: mode, endpoints, scouting.

Every service opens its session through `open_session`, so that tests (loopback endpoints,
scouting off), local mode (one in-process session with no sockets at all) and deployments
(a zenohd router, TLS) differ only in a `ZenohConfig`. A session that cannot open (a bad
endpoint, nothing listening where a client connects, a port in use, a config file that does
not load) is the user's to fix: `UserError` naming the endpoints, not a Zenoh traceback.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import zenoh

from services.errors import UserError, zenoh_message


@dataclass
class ZenohConfig:
    mode: str = "peer"  # "peer" or "client" (client needs `connect`, e.g. a zenohd router)
    listen: list[str] = field(default_factory=list)  # e.g. ["tcp/127.0.0.1:7447"]
    connect: list[str] = field(default_factory=list)  # e.g. ["tcp/127.0.0.1:7447"]
    scouting: bool = False  # multicast/gossip discovery; off in tests and local mode
    config_file: str | None = None  # a full zenoh JSON5 config; the fields above override it
    # Zenoh's shared-memory transport (on by default in Zenoh, used lazily for messages over
    # 3 KB between processes of one host) starts two SCHED_FIFO watchdog threads in every
    # process that uses it. On a loaded 2-core host they starved the process: a learner
    # whose summary was printed stayed alive over 60 s with only those two threads left
    # (`Cluster`'s kernel-thread dump), and roles missed status and sample deadlines. Off
    # unless asked for; loopback TCP carries the same messages.
    shared_memory: bool = False

    @classmethod
    def loopback_listener(cls, port: int) -> ZenohConfig:
        return cls(listen=[f"tcp/127.0.0.1:{port}"])

    @classmethod
    def loopback_client(cls, port: int) -> ZenohConfig:
        return cls(connect=[f"tcp/127.0.0.1:{port}"])


def to_zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    try:
        zc = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise UserError(f"zenoh config {cfg.config_file}: {zenoh_message(exc)}") from exc
    for key, value, flag in (("mode", cfg.mode, "--mode"),
                             ("listen/endpoints", list(cfg.listen), "--listen"),
                             ("connect/endpoints", list(cfg.connect), "--connect")):
        try:
            zc.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise UserError(f"{flag} {value}: {zenoh_message(exc)}") from exc
    zc.insert_json5("scouting/multicast/enabled", json.dumps(bool(cfg.scouting)))
    zc.insert_json5("scouting/gossip/enabled", json.dumps(bool(cfg.scouting)))
    zc.insert_json5("transport/shared_memory/enabled", json.dumps(bool(cfg.shared_memory)))
    return zc


def open_session(cfg: ZenohConfig | None = None) -> zenoh.Session:
    """Open a Zenoh session; with the default config it opens no sockets (in-process only)."""
    cfg = cfg or ZenohConfig()
    zc = to_zenoh_config(cfg)
    try:
        return zenoh.open(zc)
    except zenoh.ZError as exc:
        where = " ".join(f"{name}={value}" for name, value in
                         (("listen", cfg.listen), ("connect", cfg.connect)) if value)
        hint = (" (is a router or the peer up and listening there?)"
                if cfg.connect and "connect" in str(exc).lower() else "")
        raise UserError(f"cannot open a Zenoh session (mode={cfg.mode} {where}): "
                        f"{zenoh_message(exc)}{hint}") from exc


SECURE_SCHEMES = ("tls", "quic")  # the link schemes that authenticate both ends (mutual TLS)


def links_authenticated(cfg: ZenohConfig) -> bool:
    """True if every link a session of `cfg` can make is TLS or QUIC (the router's ACL then
    decides who may publish what: deploy/zenohd/router-tls.json5) and no scouting finds
    other peers; an in-process session (no endpoints) has no links at all."""
    if cfg.scouting:
        return False
    zc = to_zenoh_config(cfg)
    endpoints = [*json.loads(zc.get_json("connect/endpoints") or "[]"),
                 *json.loads(zc.get_json("listen/endpoints") or "[]")]
    return all(str(e).split("/", 1)[0] in SECURE_SCHEMES for e in endpoints)
