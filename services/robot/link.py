"""The Zenoh side of the real-robot env: ROS 2 topics as zenoh-bridge-ros2dds exposes them.

zenoh-bridge-ros2dds routes each ROS 2 topic to the Zenoh key expression made of the topic
name without its leading slash, under the bridge's `namespace` if one is configured
(`/camera/color/image_raw` with namespace `/franka1` -> `franka1/camera/color/image_raw`),
and the payload is the CDR-serialised message, the same bytes as on DDS (4-byte
encapsulation header included). `ZenohRobotLink` speaks exactly that, so a plain Zenoh peer
can read the robot's sensors and publish its targets with no ROS install.

It implements `vtt.envs.robot.RobotLink`: subscribe-latest per topic with receive times (the
Zenoh callback thread stores the newest sample and wakes waiters), publish (reliable,
CongestionControl.BLOCK so a target is never silently dropped), and request/reply on a
control key (a Zenoh query, used by the automatic reset).
"""

from __future__ import annotations

import atexit
import contextlib
import threading
import time
import weakref

import zenoh

from vtt.envs.robot import Received


def topic_key(topic: str, namespace: str = "") -> str:
    """The Zenoh key expression zenoh-bridge-ros2dds uses for a ROS 2 topic name."""
    name = topic.strip("/")
    if not name or "//" in name or any(c in name for c in "*$?#"):
        raise ValueError(f"not a valid ROS 2 topic name for a Zenoh key: {topic!r}")
    ns = namespace.strip("/")
    return f"{ns}/{name}" if ns else name


class ZenohRobotLink:
    """`RobotLink` over a Zenoh session (owned: closed by `close()` when `own_session`)."""

    def __init__(self, session: zenoh.Session, namespace: str = "", own_session: bool = False):
        self.session = session
        self.namespace = namespace
        self._own = own_session
        self._cond = threading.Condition()
        self._latest: dict[str, Received] = {}
        self._subs: dict[str, zenoh.Subscriber] = {}
        self._pubs: dict[str, zenoh.Publisher] = {}
        if own_session:
            _close_before_thread_join(self)

    def key(self, topic: str) -> str:
        return topic_key(topic, self.namespace)

    def now(self) -> float:
        return time.monotonic()

    def subscribe(self, topic: str) -> None:
        if topic in self._subs:
            return

        def on_sample(sample: zenoh.Sample, topic: str = topic) -> None:
            payload = sample.payload.to_bytes()
            with self._cond:
                prev = self._latest.get(topic)
                count = 1 if prev is None else prev.count + 1
                self._latest[topic] = Received(payload, time.monotonic(), count)
                self._cond.notify_all()

        self._subs[topic] = self.session.declare_subscriber(self.key(topic), on_sample)

    def latest(self, topic: str) -> Received | None:
        with self._cond:
            return self._latest.get(topic)

    def wait(self, timeout: float) -> None:
        with self._cond:
            self._cond.wait(timeout)

    def publish(self, topic: str, payload: bytes) -> None:
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self.session.declare_publisher(
                self.key(topic), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
            self._pubs[topic] = pub
        pub.put(payload)

    def request(self, key: str, payload: bytes, timeout: float) -> bytes:
        replies = self.session.get(key, payload=payload, timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            raise RuntimeError(f"request on {key!r} failed: {reply.err.payload.to_string()}")
        raise TimeoutError(f"no reply on {key!r} within {timeout}s")

    def close(self) -> None:
        for entity in [*self._subs.values(), *self._pubs.values()]:
            with contextlib.suppress(Exception):  # the session may already be closed
                entity.undeclare()
        self._subs.clear()
        self._pubs.clear()
        if self._own:
            self._own = False  # closed once, whether by the caller or at exit
            self.session.close()


def _close_before_thread_join(link: ZenohRobotLink) -> None:
    """Close `link` when the interpreter exits, if nobody did. Zenoh runs each subscriber's
    Python callback on a non-daemon thread, and an interpreter ending with the session open
    waits for those threads forever (a script that forgets `env.close()` never exits).
    threading's pre-join hook (the one concurrent.futures uses) runs before they are joined;
    atexit would run after, too late."""
    ref = weakref.ref(link)

    def close() -> None:
        alive = ref()
        if alive is not None:
            alive.close()

    register = getattr(threading, "_register_atexit", None)
    with contextlib.suppress(RuntimeError):  # the interpreter is already shutting down
        (register or atexit.register)(close)
