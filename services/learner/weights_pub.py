"""Publish the actor's weights: the latest on the `weights` queryable, news on `weights/announce`.

    pub = WeightsPublisher(session, run="r1").start()
    pub.publish(version=3, learner_step=1200, arrays={"encoder.x": np.ndarray, ...})

`publish` encodes one `Weights` message (with its digest) and keeps its bytes; every get on
`vtt/<run>/weights` is answered with the newest, so a late joiner needs nothing else; then a
`WeightsAnnounce` tells the running actors to fetch it. Versions must increase.
"""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from proto import keys
from proto.messages import Weights


class WeightsPublisher:
    def __init__(self, session: zenoh.Session, run: str):
        self.session = session
        self.run = keys.check_id(run, "run")
        self._latest: bytes | None = None
        self.version = 0
        self.learner_step = 0
        self.digest = ""
        self.served = 0  # gets answered
        self._lock = threading.Lock()
        self._entities: list = []

    def start(self) -> WeightsPublisher:
        s = self.session
        self._entities.append(s.declare_queryable(keys.weights(self.run), self._on_query))
        self._announcer = s.declare_publisher(
            keys.weights_announce(self.run),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._entities.append(self._announcer)
        return self

    def publish(self, version: int, learner_step: int, arrays: dict[str, np.ndarray]) -> Weights:
        if version <= self.version:
            raise ValueError(f"weights version must increase: {version} after {self.version}")
        msg = Weights.from_arrays(self.run, int(version), int(learner_step), arrays)
        payload = msg.encode()
        with self._lock:
            self._latest = payload
            self.version, self.learner_step, self.digest = msg.version, msg.learner_step, msg.digest
        self._announcer.put(msg.announce().encode())
        return msg

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            payload = self._latest
        if payload is None:
            return  # nothing yet: the asker times out and retries
        query.reply(keys.weights(self.run), payload,
                    congestion_control=zenoh.CongestionControl.BLOCK)
        self.served += 1

    def close(self) -> None:
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:  # the session may be closed already
                continue
        self._entities.clear()
