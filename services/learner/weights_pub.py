"""Publish the actor's weights: the latest on the `weights` queryable, news on `weights/announce`.

    pub = WeightsPublisher(session, run="r1", state_path="runs/x/weights_version.json").start()
    pub.publish(version=pub.version + 1, learner_step=1200, arrays={"encoder.x": ...})

`publish` encodes one `Weights` message (with its digest, and its tag when the publisher has
the run's weights key: proto/signing.py) and keeps its bytes; every get on
`vtt/<run>/weights` is answered with the newest, so a late joiner needs nothing else; then a
`WeightsAnnounce` tells the running actors to fetch it.

Versions never repeat, across restarts too: actors take only strictly newer versions, so a
reissued number would leave them on the old weights while they report no lag. Hence
`version` (the highest ever announced, as far as this publisher knows) starts from

- `state_path`, where every version is recorded durably (written, fsynced, renamed) BEFORE
  it is announced: a learner killed at any point and resumed, whatever its checkpoint's
  version, continues above every version it ever announced;
- a get on `weights` at start: a publisher of the same run still serving;
- `floor(v)`: what the caller knows besides (its checkpoint, the replay's newest
  `policy_version`).

`publish(v)` refuses any v <= `version`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
from pathlib import Path

import numpy as np
import zenoh

from proto import keys
from proto.errors import ProtocolError
from proto.messages import Weights

log = logging.getLogger(__name__)


class WeightsPublisher:
    def __init__(self, session: zenoh.Session, run: str, state_path: str | Path | None = None,
                 probe_timeout_s: float = 1.0, key: bytes | None = None):
        self.session = session
        self.key = key  # sign every message (proto/signing.py); None: unsigned
        self.run = keys.check_id(run, "run")
        self.state_path = None if state_path is None else Path(state_path)
        self.probe_timeout_s = probe_timeout_s
        self._latest: bytes | None = None
        self.version = self._recorded()
        self.learner_step = 0
        self.digest = ""
        self.served = 0  # gets answered
        self._lock = threading.Lock()
        self._entities: list = []

    def start(self) -> WeightsPublisher:
        s = self.session
        self.floor(self._served_elsewhere())  # before our own queryable answers
        self._entities.append(s.declare_queryable(keys.weights(self.run), self._on_query))
        self._announcer = s.declare_publisher(
            keys.weights_announce(self.run),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._entities.append(self._announcer)
        return self

    def floor(self, version: int) -> int:
        """Versions published from now on are above `version`; returns `self.version`."""
        self.version = max(self.version, int(version))
        return self.version

    def publish(self, version: int, learner_step: int, arrays: dict[str, np.ndarray]) -> Weights:
        if version <= self.version:
            raise ValueError(f"weights version must increase: {version} after {self.version}")
        msg = Weights.from_arrays(self.run, int(version), int(learner_step), arrays)
        if self.key is not None:
            msg.signed(self.key)
        payload = msg.encode()
        self._record(msg.version)  # durable before anyone can see it
        with self._lock:
            self._latest = payload
            self.version, self.learner_step, self.digest = msg.version, msg.learner_step, msg.digest
        self._announcer.put(msg.announce().encode())
        return msg

    # ------------------------------------------------------------------ version record
    def _recorded(self) -> int:
        if self.state_path is None or not self.state_path.exists():
            return 0
        try:
            data = json.loads(self.state_path.read_text())
            version = data["highest_version"]
            if type(version) is not int or version < 0:
                raise ValueError(f"bad highest_version in {data!r:.200}")
            if data.get("run") != self.run:  # another run's versions: a separate key space
                log.info("%s records run %r, not %r: ignored", self.state_path,
                         data.get("run"), self.run)
                return 0
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            # refusing to start beats reissuing versions actors already hold
            raise RuntimeError(
                f"cannot read the weights version record {self.state_path}: {e}; fix or "
                "remove it (then versions may repeat)"
            ) from None
        return version

    def _record(self, version: int) -> None:
        if self.state_path is None:
            return
        path = self.state_path
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "w") as f:
            json.dump({"run": self.run, "highest_version": int(version)}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)

    def _served_elsewhere(self) -> int:
        """The version another publisher of this run serves now (0: none answers)."""
        if self.probe_timeout_s <= 0:
            return 0
        best = 0
        try:
            for reply in self.session.get(keys.weights(self.run), timeout=self.probe_timeout_s,
                                          congestion_control=zenoh.CongestionControl.BLOCK):
                if reply.ok is None:
                    continue
                with contextlib.suppress(ProtocolError):
                    best = max(best, Weights.decode(reply.ok.payload.to_bytes(), run=self.run)
                               .version)
        except Exception as e:  # a closing session: nothing to learn
            log.debug("weights probe failed: %s", e)
        return best

    # ------------------------------------------------------------------ serving
    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            payload = self._latest
        if payload is None:
            return  # nothing yet: the asker times out and retries
        # the reply takes the query's congestion control (the asker's `get` asks for BLOCK);
        # zenoh ignores one given here
        query.reply(keys.weights(self.run), payload)
        self.served += 1

    def close(self) -> None:
        for e in reversed(self._entities):
            try:
                e.undeclare()
            except Exception:  # the session may be closed already
                continue
        self._entities.clear()
