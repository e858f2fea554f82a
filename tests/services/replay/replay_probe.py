"""An actor's side of the wire for the replay service tests (imported by the tests)."""

from __future__ import annotations

import threading
import time

import zenoh

from proto import Ack, keys

RUN = "t1"


class Probe:
    """An actor's side of the wire: publish chunks (BLOCK, reliable), collect acks."""

    def __init__(self, session: zenoh.Session, actor_id: str = "a1", run: str = RUN):
        self.session, self.actor_id, self.run = session, actor_id, run
        self.acks: list[Ack] = []
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(keys.acks(run, actor_id), self._on_ack)
        self.pub = session.declare_publisher(
            keys.chunks(run, actor_id),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )

    def _on_ack(self, sample):
        ack = Ack.decode(sample.payload.to_bytes(), run=self.run)
        with self._cond:
            self.acks.append(ack)
            self._cond.notify_all()

    def send(self, chunk_or_bytes) -> None:
        data = chunk_or_bytes if isinstance(chunk_or_bytes, bytes) else chunk_or_bytes.encode()
        self.pub.put(data)

    def acks_for(self, seq: int) -> list[Ack]:
        with self._cond:
            return [a for a in self.acks if a.chunk_seq == seq]

    def wait_ack(self, seq: int, timeout: float = 10.0, count: int = 1) -> Ack | None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                got = [a for a in self.acks if a.chunk_seq == seq]
                if len(got) >= count:
                    return got[count - 1]
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def send_until_acked(self, chunk, timeout: float = 10.0) -> Ack:
        """Resend until the first ack (the first put may precede route propagation)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send(chunk)
            ack = self.wait_ack(chunk.chunk_seq, 0.3)
            if ack is not None:
                return ack
        raise AssertionError(f"chunk {chunk.chunk_seq} never acked")

    def close(self):
        self._sub.undeclare()
        self.pub.undeclare()
