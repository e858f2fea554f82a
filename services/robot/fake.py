"""The fake robot: the pushing sim speaking the real robot's ROS 2 topics over Zenoh.

It publishes what the real cell publishes, with the same message types and the same CDR
bytes, on the same keys (`services.robot.link.topic_key`): the camera `sensor_msgs/Image`
(rgb8 or bgr8, at the sim's render size), the F/T `geometry_msgs/WrenchStamped` (the sim's
wrench plus a constant sensor offset, as a raw sensor reads, so that the env's bias zeroing
is exercised), the EE and object `geometry_msgs/PoseStamped`, and the goal pose when the
config names a goal topic (otherwise it moves the sim's target to `goal_position`).
It consumes the EE target `PoseStamped`: each target received drives one sim step of the
hand toward it. It answers reset requests (a Zenoh query on `reset_key`, payload
`{"seed": int|null}`, reply `{"ok": true}`) by resetting the sim.

Between commands it republishes the last state at `rate_hz`, stamped with the time the
state was captured (as a camera stamps frames), so a streaming watchdog stays happy while
stamps still tell old data from new. Faults for the safety tests: `drop` topics are never
published; `stall` topics stop after `stall_after` steps of an episode. Sensor faults for the
vision-touch guard (`fault`, `fault_start`, `fault_level`: `vtt.faults`, the sim envs' own)
change what the camera and the F/T sensor publish from step `fault_start` of every episode
on, while the poses stay true.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from vtt.envs import ros_msgs
from vtt.envs.robot import RobotConfig

DEFAULT_WRENCH_OFFSET = (0.4, -0.3, -9.9, 0.02, -0.01, 0.005)  # N, Nm: bias + hand weight
# the sim pushing task as the real cell has it, not the paper's (whose hand band is 3.5 cm
# high, 10..55 cm out, whose block weighs 45..55 kg, and whose action runs until the hand
# is there): the real robot homes at 25 cm and pushes a light block
CELL_SIM = {"workspace_low": (0.25, -0.35, 0.005), "workspace_high": (0.80, 0.35, 0.45),
            "block_low": (0.42, -0.15), "block_high": (0.62, 0.15),
            "block_mass": (0.1, 0.5), "block_inertia": 1.25e-4, "block_friction": 0.5,
            # a real arm runs one control period per target, it does not wait to get there
            "arm_force": 87.0, "max_substeps": 12, "hand_yaw": 0.0}
CELL_GOAL_LOW, CELL_GOAL_HIGH = (0.40, -0.22), (0.68, 0.22)  # m, the goal area (goal topic)


@dataclass
class FakeRobotOptions:
    seed: int | None = 0
    image_size: int = 84  # sim render size; the env crops and resizes to 84
    encoding: str = "rgb8"  # or "bgr8"
    rate_hz: float = 30.0  # republish rate while no command arrives
    wrench_offset: tuple[float, ...] = DEFAULT_WRENCH_OFFSET
    drop: list[str] = field(default_factory=list)  # topics never published
    stall: list[str] = field(default_factory=list)  # topics that stop after stall_after steps
    stall_after: int = 3
    sim_overrides: dict = field(default_factory=dict)  # extra vtt.envs.make("pushing") options
    fault: str | None = None  # a vtt.faults sensor fault, from step fault_start of each episode
    fault_start: int = 20
    fault_level: float | None = None


class FakeRobot:
    """Runs until `stop()`; call `serve()` in the main thread."""

    def __init__(self, session, cfg: RobotConfig, opts: FakeRobotOptions):
        from services.robot.link import topic_key
        from vtt import envs

        if opts.encoding not in ("rgb8", "bgr8"):
            raise ValueError(f"encoding must be 'rgb8' or 'bgr8', got {opts.encoding!r}")
        self.session, self.cfg, self.opts = session, cfg, opts
        overrides = {"image_size": opts.image_size, "terminate_on_success": False,
                     "max_episode_steps": 10**9, **CELL_SIM, "fault": opts.fault,
                     "fault_start": opts.fault_start, "fault_level": opts.fault_level,
                     **opts.sim_overrides}
        self.env = envs.make("pushing", seed=opts.seed, **overrides)
        t = cfg.topics
        self.outputs = {t.image: None, t.wrench: None, t.ee_pose: None, t.object_pose: None}
        if t.goal_pose is not None:
            self.outputs[t.goal_pose] = None
        for name in [*opts.drop, *opts.stall]:
            if name not in self.outputs:
                raise ValueError(f"drop/stall topic {name!r} is not one of {sorted(self.outputs)}")
        self._key = lambda topic: topic_key(topic, cfg.namespace)
        self._pubs = {topic: session.declare_publisher(self._key(topic)) for topic in self.outputs}
        self._wake = threading.Event()
        self._targets: deque[bytes] = deque(maxlen=1)
        self._resets: deque = deque()
        self._sub = session.declare_subscriber(self._key(t.ee_target), self._on_target)
        self._queryable = session.declare_queryable(cfg.reset_key, self._on_reset)
        self._stop = threading.Event()
        self._payloads: dict[str, bytes] = {}
        self.episode_steps = 0
        self.targets_received = 0

    # Zenoh callbacks run on Zenoh's threads: hand the work to the serving thread
    def _on_target(self, sample) -> None:
        self._targets.append(sample.payload.to_bytes())
        self._wake.set()

    def _on_reset(self, query) -> None:
        self._resets.append(query)
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()

    def _reset(self, seed) -> None:
        obs, _ = self.env.reset(seed=seed)
        if self.cfg.topics.goal_pose is None:  # no goal topic: the goal is the config's
            g = self.cfg.goal_position
        else:  # the cell's goal area, at least 15 cm from the block (the paper task draws
            # its target all round the block, partly outside the cell's reach)
            block, rng = self.env.block_pos()[:2], self.env.np_random
            for _ in range(100):
                g = rng.uniform(CELL_GOAL_LOW, CELL_GOAL_HIGH)
                if np.linalg.norm(g - block) >= 0.15:
                    break
        self.env.p.resetBasePositionAndOrientation(self.env.target, (g[0], g[1], 0.001),
                                                   (0, 0, 0, 1))
        self.episode_steps = 0
        self._capture(obs["rgb"], obs["wrench"])  # what the sensors show (faults included)

    def _step_toward(self, payload: bytes) -> None:
        target = ros_msgs.decode_pose(payload).position
        env = self.env
        # a sim action is a displacement from the *measured* hand (`PandaEnv.move_hand`), so
        # the action that makes the sim's hand target the commanded pose is measured from
        # ee_pos(); measured from the previous hand target, each step's error was the hand's
        # lag or overshoot, and it compounded (a descent to 2 cm drove the fingers into the
        # table: the env's force stop ended 19 of 20 episodes)
        action = np.clip((target - env.ee_pos()) / env.cfg.action_scale, -1.0, 1.0)
        obs, *_ = env.step(action.astype(np.float32))
        self.episode_steps += 1
        self.targets_received += 1
        self._capture(obs["rgb"], obs["wrench"])

    def _capture(self, rgb_chw: np.ndarray, wrench: np.ndarray) -> None:
        """Encode the current sim state once, stamped now (the capture time)."""
        env, t, stamp = self.env, self.cfg.topics, time.time()
        frame = self.cfg.base_frame
        raw = np.asarray(wrench, np.float64) + np.asarray(self.opts.wrench_offset, np.float64)
        block_pos, block_orn = env.p.getBasePositionAndOrientation(env.block)
        payloads = {
            t.image: ros_msgs.encode_image(np.ascontiguousarray(rgb_chw.transpose(1, 2, 0)),
                                           stamp, "camera_color_optical_frame", self.opts.encoding),
            t.wrench: ros_msgs.encode_wrench(raw, stamp, "ft_sensor"),
            t.ee_pose: ros_msgs.encode_pose(env.ee_pos(), env.ee_orn(), stamp, frame),
            t.object_pose: ros_msgs.encode_pose(block_pos, block_orn, stamp, frame),
        }
        if t.goal_pose is not None:
            payloads[t.goal_pose] = ros_msgs.encode_pose(env.target_pos(), (0, 0, 0, 1), stamp, frame)
        self._payloads = payloads

    def _publish(self) -> None:
        for topic, payload in self._payloads.items():
            if topic in self.opts.drop:
                continue
            if topic in self.opts.stall and self.episode_steps > self.opts.stall_after:
                continue
            self._pubs[topic].put(payload)

    def serve(self, ready: threading.Event | None = None) -> None:
        self._reset(self.opts.seed)
        self._publish()
        if ready is not None:
            ready.set()
        period = 1.0 / self.opts.rate_hz
        last = time.monotonic()
        while not self._stop.is_set():
            self._wake.wait(max(0.0, last + period - time.monotonic()))
            self._wake.clear()
            if self._resets:
                query = self._resets.popleft()
                seed = json.loads(query.payload.to_bytes().decode() or "{}").get("seed") \
                    if query.payload is not None else None
                self._targets.clear()
                self._reset(seed)
                self._publish()
                query.reply(query.key_expr, json.dumps({"ok": True, "seed": seed}).encode())
                query.drop()
            elif self._targets:
                self._step_toward(self._targets.popleft())
                self._publish()
            elif time.monotonic() - last >= period:
                self._publish()  # republish the last capture, old stamps and all
            else:
                continue
            last = time.monotonic()

    def close(self) -> None:
        for entity in [self._sub, self._queryable, *self._pubs.values()]:
            with contextlib.suppress(Exception):  # the session may already be closed
                entity.undeclare()
        self.env.close()
