"""A router on loopback for the tests that run the services as separate processes: the
`cluster` fixture (the run id is the test module's CLUSTER_RUN)."""

from __future__ import annotations

import time

import pytest

from services.launch.cluster import Cluster

TINY_AGENT = ["--preset", "tiny"]


@pytest.fixture
def cluster(request, tmp_path):
    c = Cluster(tmp_path, run=getattr(request.module, "CLUSTER_RUN", "sys"), task="reach",
                agent_args=TINY_AGENT)
    c.start_router()
    time.sleep(0.5)
    yield c
    c.stop()
