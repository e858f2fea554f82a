"""Opening Zenoh sessions from a small config: mode, endpoints, scouting.

Every service opens its session through `open_session`, so that tests (loopback endpoints,
scouting off), local mode (one in-process session with no sockets at all) and deployments
(a zenohd router, TLS) differ only in a `ZenohConfig`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import zenoh


@dataclass
class ZenohConfig:
    mode: str = "peer"  # "peer" or "client" (client needs `connect`, e.g. a zenohd router)
    listen: list[str] = field(default_factory=list)  # e.g. ["tcp/127.0.0.1:7447"]
    connect: list[str] = field(default_factory=list)  # e.g. ["tcp/127.0.0.1:7447"]
    scouting: bool = False  # multicast/gossip discovery; off in tests and local mode
    config_file: str | None = None  # a full zenoh JSON5 config; the fields above override it

    @classmethod
    def loopback_listener(cls, port: int) -> ZenohConfig:
        return cls(listen=[f"tcp/127.0.0.1:{port}"])

    @classmethod
    def loopback_client(cls, port: int) -> ZenohConfig:
        return cls(connect=[f"tcp/127.0.0.1:{port}"])


def to_zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    zc = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    zc.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(bool(cfg.scouting)))
    zc.insert_json5("scouting/gossip/enabled", json.dumps(bool(cfg.scouting)))
    return zc


def open_session(cfg: ZenohConfig | None = None) -> zenoh.Session:
    """Open a Zenoh session; with the default config it opens no sockets (in-process only)."""
    return zenoh.open(to_zenoh_config(cfg or ZenohConfig()))
