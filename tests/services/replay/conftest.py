"""Fixtures for the replay service tests: a live ReplayServer and an actor-side probe,
each on its own real Zenoh session over loopback TCP (scouting off)."""

from __future__ import annotations

import pytest
from replay_probe import RUN, Probe

from services.replay.config import ReplayConfig
from services.replay.server import ReplayServer
from services.transport import ZenohConfig, open_session


@pytest.fixture
def sessions(port):
    server_s = open_session(ZenohConfig.loopback_listener(port))
    client_s = open_session(ZenohConfig.loopback_client(port))
    yield server_s, client_s
    client_s.close()
    server_s.close()


@pytest.fixture
def make_replay(sessions):
    servers = []

    def make(**overrides) -> ReplayServer:
        cfg = ReplayConfig(**{"run": RUN, "capacity_steps": 2000, "action_dim": 3, "sample_threads": 1,
                              **overrides})
        srv = ReplayServer(sessions[0], cfg).start()
        servers.append(srv)
        return srv

    yield make
    for s in servers:
        s.close()


@pytest.fixture
def probe(sessions):
    p = Probe(sessions[1])
    yield p
    p.close()
