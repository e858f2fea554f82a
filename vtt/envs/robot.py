"""The real-robot env: the sim tasks' API and observation, served by a ROS 2 robot.

`RobotEnv` is a gymnasium Env that looks, to the policy and to the rest of the system, like
the simulated pushing task: obs `{"rgb": uint8 (3, 84, 84), "wrench": float32 (6,)}`,
`info` with `contact` and `success`, actions in [-1, 1]^3 (dx, dy, dz times
`action_scale_m` metres), `task`, `max_episode_steps` (100 for the real pushing task),
`expert_action()` (a scripted pusher working from the poses the env sees).

It talks to the robot through an injected `RobotLink` (a small protocol: subscribe to ROS
topics, read the latest message of each with its receive time, publish, request). The link
carries CDR bytes of ROS 2 messages (`vtt.envs.ros_msgs`); `services.robot` implements it
over Zenoh the way zenoh-bridge-ros2dds exposes topics. This module imports no zenoh.

One step:
  1. watchdog: every streamed topic heard within `safety.stale_timeout_s`, else hold + error;
  2. target = measured EE + action * action_scale_m, limited to `safety.max_step_m` from the
     measured EE and clipped into the workspace box (`vtt.envs.robot_safety`);
  3. publish the target PoseStamped;
  4. wait until every streamed topic (image, wrench, EE pose, object pose) has a message
     received after the command + `settle_s` (and, with `check_stamps`, stamped no earlier
     than the command); none within `stale_timeout_s`: hold + `StaleTopicError`;
  5. observation: image cropped and resized to 84x84, wrench minus the bias measured at
     reset; contact = force norm > `contact_threshold_n`;
  6. reward: +`success_bonus` when the object is within `success_radius_m` (xy) of the goal
     (the episode terminates), else -`distance_penalty` * distance; a force or torque over
     the limit ends the episode (`truncated`, info["safety_stop"]) and commands a hold.

Reset: the start check (never a command before every required topic is heard), then the
configured routine (`reset_mode`): "operator" (drive home, ask on the terminal),
"auto" (a request on `reset_key`, answered by the fake robot or an automatic reset node),
or "home" (drive home only); then the wrench bias is the mean of `wrench_bias_samples`
readings with the hand in free space.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import gymnasium as gym
import numpy as np

from vtt.envs import ros_msgs
from vtt.envs.robot_safety import (
    MissingTopicError,
    RobotSafetyError,
    SafetyConfig,
    StaleTopicError,
    safe_target,
    stale_topics,
    wrench_violation,
)
from vtt.guard import GuardConfig

RESET_MODES = ("operator", "auto", "home")


# --------------------------------------------------------------------------- config
@dataclass
class TopicsConfig:
    """ROS 2 topic names (with the leading slash, as `ros2 topic list` prints them)."""

    image: str = "/camera/camera/color/image_raw"  # sensor_msgs/msg/Image, rgb8 or bgr8
    wrench: str = "/ft_sensor/wrench"  # geometry_msgs/msg/WrenchStamped (ATI via netft driver)
    ee_pose: str = "/franka_robot_state_broadcaster/current_pose"  # geometry_msgs/msg/PoseStamped
    object_pose: str = "/object_pose"  # geometry_msgs/msg/PoseStamped (AprilTag on the block)
    goal_pose: str | None = None  # PoseStamped of the goal; None: RobotConfig.goal_position
    ee_target: str = "/cartesian_impedance_controller/target_pose"  # PoseStamped we publish


@dataclass
class ImageConfig:
    crop: list[int] | None = None  # [x0, y0, width, height] in camera pixels; None: centre square
    size: int = 84  # output is size x size (the models take 84)


@dataclass
class RobotConfig:
    """Everything about one robot cell. Defaults: Franka + ATI F/T + RealSense, pushing."""

    task: str = "pushing"
    max_episode_steps: int = 100
    namespace: str = ""  # Zenoh key prefix (zenoh-bridge-ros2dds `namespace`), e.g. "franka1"
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    image: ImageConfig = field(default_factory=ImageConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    # the vision-touch guard the robot actor arms (vtt/guard.py; docs/ROBOT.md): threshold or
    # calibration file, k, window; armed only when it gives a threshold
    guard: GuardConfig = field(default_factory=GuardConfig)
    base_frame: str = "panda_link0"  # frame_id of the target we publish; poses must be in it
    action_scale_m: float = 0.02  # metres of EE motion per step at |a| = 1
    target_orientation: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])  # xyzw, hand down
    home_position: list[float] = field(default_factory=lambda: [0.5, 0.0, 0.25])
    home_tolerance_m: float = 0.01
    home_timeout_s: float = 30.0
    goal_position: list[float] = field(default_factory=lambda: [0.6, 0.1, 0.0])
    success_radius_m: float = 0.077  # object-goal xy distance for success (the sim's 7.7 cm)
    success_bonus: float = 25.0
    distance_penalty: float = 10.0  # reward = -distance_penalty * distance (m) otherwise
    contact_threshold_n: float = 15.0  # contact label = |force| > this (no ground truth)
    reset_mode: str = "operator"  # one of RESET_MODES
    reset_key: str = "vtt/robot/reset"  # Zenoh key of the reset request (reset_mode="auto")
    reset_timeout_s: float = 15.0
    zero_wrench_at_reset: bool = True
    wrench_bias_samples: int = 10  # readings averaged for the bias (hand still, free space)
    settle_s: float = 0.05  # data must arrive this long after the command to count
    check_stamps: bool = False  # also require header stamps >= command stamp (synced clocks)
    poll_s: float = 0.005  # longest wait between checks for new data
    expert_push_height_m: float = 0.02  # scripted pusher: EE height while pushing
    expert_travel_height_m: float = 0.09  # EE height while moving around the object
    expert_standoff_m: float = 0.055  # distance behind the object centre to start a push

    def __post_init__(self) -> None:
        if self.reset_mode not in RESET_MODES:
            raise ValueError(f"reset_mode must be one of {RESET_MODES}, got {self.reset_mode!r}")
        for name in ("action_scale_m", "success_radius_m", "home_tolerance_m", "home_timeout_s",
                     "reset_timeout_s", "poll_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.max_episode_steps < 1 or self.wrench_bias_samples < 1 or self.settle_s < 0:
            raise ValueError("max_episode_steps >= 1, wrench_bias_samples >= 1, settle_s >= 0")
        for name, n in (("target_orientation", 4), ("home_position", 3), ("goal_position", 3)):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have {n} numbers, got {getattr(self, name)!r}")
        if self.image.crop is not None and (len(self.image.crop) != 4
                                            or min(self.image.crop[2:]) < 1):
            raise ValueError(f"image.crop must be [x0, y0, width, height], got {self.image.crop}")
        for topic in dataclasses.asdict(self.topics).values():
            if topic is not None and not topic.startswith("/"):
                raise ValueError(f"topic names are absolute ROS names starting with '/': {topic!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RobotConfig:
        """Build from nested dicts (as in a JSON file); unknown keys raise ValueError."""
        return _from_dict(cls, data, "robot")

    @classmethod
    def load(cls, path: str | Path) -> RobotConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _from_dict(cls, data: dict[str, Any], where: str):
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a JSON object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown {where} config key(s) {unknown}; allowed: {sorted(fields)}")
    nested = {"topics": TopicsConfig, "image": ImageConfig, "safety": SafetyConfig}
    kwargs = {}
    for key, value in data.items():
        if cls is RobotConfig and key == "guard":
            kwargs[key] = GuardConfig.from_dict(value)
            continue
        sub = nested.get(key) if cls is RobotConfig else None
        kwargs[key] = _from_dict(sub, value, f"{where}.{key}") if sub else value
    return cls(**kwargs)


# --------------------------------------------------------------------------- link protocol
@dataclass(frozen=True)
class Received:
    """The latest message heard on one topic."""

    payload: bytes  # CDR bytes of the ROS 2 message
    time: float  # receive time on the link's clock (`RobotLink.now()`), seconds
    count: int  # messages received on this topic so far (1 for the first)


class RobotLink(Protocol):
    """How `RobotEnv` reaches the robot; `services.robot.link.ZenohRobotLink` implements it."""

    def subscribe(self, topic: str) -> None:
        """Start keeping the latest message of ROS topic `topic`."""

    def latest(self, topic: str) -> Received | None:
        """The newest message of a subscribed topic, or None if none was heard yet."""

    def wait(self, timeout: float) -> None:
        """Block until any new message arrives or `timeout` seconds pass."""

    def publish(self, topic: str, payload: bytes) -> None:
        """Publish CDR bytes on ROS topic `topic`."""

    def request(self, key: str, payload: bytes, timeout: float) -> bytes:
        """A request/reply on a control key (not a ROS topic); raises TimeoutError."""

    def now(self) -> float:
        """The clock of `Received.time` (monotonic seconds)."""

    def close(self) -> None: ...


# --------------------------------------------------------------------------- image
def crop_and_resize(rgb: np.ndarray, cfg: ImageConfig) -> np.ndarray:
    """An (H, W, 3) camera image -> (3, size, size) uint8: crop (box or centre square), resize."""
    h, w, _ = rgb.shape
    if cfg.crop is None:
        side = min(h, w)
        x0, y0, cw, ch = (w - side) // 2, (h - side) // 2, side, side
    else:
        x0, y0, cw, ch = (int(v) for v in cfg.crop)
        if x0 < 0 or y0 < 0 or x0 + cw > w or y0 + ch > h:
            raise ValueError(f"image.crop {cfg.crop} does not fit the {w}x{h} camera image")
    patch = rgb[y0:y0 + ch, x0:x0 + cw]
    if patch.shape[:2] != (cfg.size, cfg.size):
        from PIL import Image as PILImage

        patch = np.asarray(PILImage.fromarray(np.ascontiguousarray(patch)).resize(
            (cfg.size, cfg.size), PILImage.BILINEAR))
    return np.ascontiguousarray(patch.transpose(2, 0, 1))


# --------------------------------------------------------------------------- env
class RobotEnv(gym.Env):
    """The real-robot env (see the module docstring)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"]}

    def __init__(self, link: RobotLink, config: RobotConfig | None = None,
                 operator_prompt: Callable[[str], str] = input):
        self.cfg = config or RobotConfig()
        self.link = link
        self.task = self.cfg.task
        self.max_episode_steps = self.cfg.max_episode_steps
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        s = self.cfg.image.size
        self.observation_space = gym.spaces.Dict({
            "rgb": gym.spaces.Box(0, 255, (3, s, s), np.uint8),
            "wrench": gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
        })
        self._prompt = operator_prompt
        t = self.cfg.topics
        self._kinds = {t.image: ros_msgs.IMAGE, t.wrench: ros_msgs.WRENCH,
                       t.ee_pose: ros_msgs.POSE, t.object_pose: ros_msgs.POSE}
        self._streamed = list(self._kinds)  # must be fresh after every command
        if t.goal_pose is not None:
            self._kinds[t.goal_pose] = ros_msgs.POSE  # required once, then its latest is used
        self._started = False
        self._needs_reset = True
        self._bias = np.zeros(6)
        self._decoded: dict[str, tuple[int, Any]] = {}
        self._ee: ros_msgs.Pose | None = None
        self._last_rgb: np.ndarray | None = None
        self.step_count = 0
        self.last_info: dict[str, Any] = {}
        self.commands_sent = 0

    @property
    def wrench_bias(self) -> np.ndarray:
        """The raw sensor reading subtracted from every wrench (measured at reset)."""
        return self._bias.copy()

    # ------------------------------------------------------------------ link helpers
    def _decode(self, topic: str) -> tuple[Received, Any] | None:
        rec = self.link.latest(topic)
        if rec is None:
            return None
        cached = self._decoded.get(topic)
        if cached is None or cached[0] != rec.count:
            cached = (rec.count, ros_msgs.DECODERS[self._kinds[topic]](rec.payload))
            self._decoded[topic] = cached
        return rec, cached[1]

    def _key_hint(self) -> str:
        ns = self.cfg.namespace.strip("/")
        return f" (Zenoh keys are the topic names without the leading slash{' under ' + ns + '/' if ns else ''})"

    def _start(self) -> None:
        """Subscribe and wait for every required topic; nothing is sent before they are heard."""
        for topic in self._kinds:
            self.link.subscribe(topic)
        deadline = self.link.now() + self.cfg.safety.start_timeout_s
        while True:
            missing = [t for t in self._kinds if self.link.latest(t) is None]
            if not missing:
                break
            left = deadline - self.link.now()
            if left <= 0:
                raise MissingTopicError(
                    f"no message heard within safety.start_timeout_s="
                    f"{self.cfg.safety.start_timeout_s}s on required topic(s) {missing}"
                    f"{self._key_hint()}; no command was sent")
            self.link.wait(min(left, 0.05))
        self._started = True
        self._ee = self._decode(self.cfg.topics.ee_pose)[1]

    def _wait_fresh(self, after: float, stamp: float | None, timeout: float,
                    topics: list[str] | None = None) -> dict[str, Any]:
        """The decoded latest message of each topic, once all arrived after `after`."""
        topics = self._streamed if topics is None else topics
        deadline = self.link.now() + timeout
        while True:
            got, missing = {}, []
            for topic in topics:
                item = self._decode(topic)
                fresh = item is not None and item[0].time > after and (
                    stamp is None or not self.cfg.check_stamps or item[1].stamp >= stamp)
                if fresh:
                    got[topic] = item[1]
                else:
                    missing.append(topic)
            if not missing:
                return got
            left = deadline - self.link.now()
            if left <= 0:
                self._hold()
                raise StaleTopicError(
                    f"no fresh message within {timeout:.2f}s on {missing}{self._key_hint()}; "
                    f"the robot was told to hold its pose")
            self.link.wait(min(left, self.cfg.poll_s))

    def _watchdog(self) -> None:
        now = self.link.now()
        last = {t: (r.time if (r := self.link.latest(t)) is not None else None)
                for t in self._streamed}
        stale = stale_topics(last, now, self.cfg.safety.stale_timeout_s)
        if stale:
            self._hold()
            raise StaleTopicError(
                f"topic(s) {stale} not heard for more than safety.stale_timeout_s="
                f"{self.cfg.safety.stale_timeout_s}s; the robot was told to hold its pose")

    def _publish_target(self, position: np.ndarray, orientation=None) -> tuple[float, float]:
        """Publish an EE target; returns (link time, header stamp) of the command."""
        stamp = time.time()
        q = self.cfg.target_orientation if orientation is None else orientation
        payload = ros_msgs.encode_pose(position, q, stamp, self.cfg.base_frame)
        sent = self.link.now()
        self.link.publish(self.cfg.topics.ee_target, payload)
        self.commands_sent += 1
        return sent, stamp

    def _hold(self) -> None:
        """Command the measured pose as the target (stop), and require a reset."""
        self._needs_reset = True
        if self._started and self._ee is not None:
            self._publish_target(self._ee.position, self._ee.orientation)

    def _move_to(self, target: np.ndarray) -> tuple[dict[str, Any], dict[str, Any]]:
        """One bounded move toward `target`; returns (fresh messages, safety flags)."""
        self._watchdog()
        current = self._ee.position
        safe, flags = safe_target(current, target, self.cfg.safety)
        sent, stamp = self._publish_target(safe)
        data = self._wait_fresh(sent + self.cfg.settle_s, stamp, self.cfg.safety.stale_timeout_s)
        self._ee = data[self.cfg.topics.ee_pose]
        flags["target"] = safe
        return data, flags

    # ------------------------------------------------------------------ reset routines
    def _go_home(self) -> None:
        home = np.asarray(self.cfg.home_position, float)
        deadline = self.link.now() + self.cfg.home_timeout_s
        while np.linalg.norm(self._ee.position - home) > self.cfg.home_tolerance_m:
            if self.link.now() > deadline:
                self._hold()
                raise RobotSafetyError(
                    f"end effector did not reach home_position {home.tolist()} within "
                    f"home_timeout_s={self.cfg.home_timeout_s}s (at {self._ee.position.tolist()})")
            data, _ = self._move_to(home)
            wrench = data[self.cfg.topics.wrench].values - self._bias
            violation = wrench_violation(wrench, self.cfg.safety)
            if violation:
                self._hold()
                raise RobotSafetyError(f"force limit while homing: {violation}; holding")

    def _auto_reset(self, seed: int | None) -> None:
        request = json.dumps({"seed": seed}).encode()
        try:
            reply = self.link.request(self.cfg.reset_key, request, self.cfg.reset_timeout_s)
        except TimeoutError as exc:
            raise RobotSafetyError(
                f"no reply to the reset request on {self.cfg.reset_key!r} within "
                f"reset_timeout_s={self.cfg.reset_timeout_s}s") from exc
        answer = json.loads(bytes(reply).decode() or "{}")
        if not answer.get("ok", False):
            raise RobotSafetyError(f"reset on {self.cfg.reset_key!r} failed: {answer}")

    def _measure_bias(self) -> None:
        """Mean of `wrench_bias_samples` new wrench readings (hand still, in free space)."""
        samples: list[np.ndarray] = []
        seen = self.link.latest(self.cfg.topics.wrench).count
        deadline = self.link.now() + self.cfg.reset_timeout_s
        while len(samples) < self.cfg.wrench_bias_samples:
            rec = self.link.latest(self.cfg.topics.wrench)
            if rec.count != seen:
                seen = rec.count
                samples.append(self._decode(self.cfg.topics.wrench)[1].values)
                continue
            if self.link.now() > deadline:
                raise StaleTopicError(
                    f"only {len(samples)} of {self.cfg.wrench_bias_samples} wrench readings on "
                    f"{self.cfg.topics.wrench!r} for the bias within {self.cfg.reset_timeout_s}s")
            self.link.wait(self.cfg.poll_s)
        self._bias = np.mean(samples, axis=0)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if not self._started:
            self._start()
        self._needs_reset = True
        self._watchdog()
        mode = self.cfg.reset_mode
        if mode == "auto":
            self._auto_reset(seed)
        else:
            self._go_home()
            if mode == "operator":
                answer = self._prompt(
                    "[vtt robot] place the object, clear the workspace, then press Enter "
                    "(q to stop): ")
                if answer.strip().lower() in ("q", "quit", "stop"):
                    raise KeyboardInterrupt("operator stopped the robot run at reset")
        ready = self.link.now()
        data = self._wait_fresh(ready, None, self.cfg.reset_timeout_s)
        self._ee = data[self.cfg.topics.ee_pose]
        if self.cfg.zero_wrench_at_reset:
            self._measure_bias()
        self.step_count = 0
        self._needs_reset = False
        obs, info = self._observe(data)
        self.last_info = info
        return obs, info

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (episode over, stopped, or never started)")
        a = np.asarray(action, np.float32)
        if a.shape != (3,):
            raise ValueError(f"robot action must have shape (3,) (dx, dy, dz), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        a = np.clip(a, -1.0, 1.0)
        desired = self._ee.position + a.astype(np.float64) * self.cfg.action_scale_m
        data, flags = self._move_to(desired)
        self.step_count += 1
        obs, info = self._observe(data)
        info.update(flags)
        violation = wrench_violation(obs["wrench"], self.cfg.safety)
        info["safety_stop"] = violation
        terminated = bool(info["success"])
        reward = self.cfg.success_bonus if terminated else -self.cfg.distance_penalty * info["distance"]
        truncated = not terminated and (self.step_count >= self.max_episode_steps or bool(violation))
        if violation:
            self._hold()
        self._needs_reset = terminated or truncated
        self.last_info = info
        return obs, float(reward), terminated, truncated, info

    def _observe(self, data: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        t = self.cfg.topics
        image: ros_msgs.Image = data[t.image]
        rgb = crop_and_resize(image.rgb, self.cfg.image)
        self._last_rgb = rgb
        wrench = (data[t.wrench].values - self._bias).astype(np.float32)
        obj = data[t.object_pose].position
        goal = (self._decode(t.goal_pose)[1].position if t.goal_pose is not None
                else np.asarray(self.cfg.goal_position, float))
        distance = float(np.linalg.norm(obj[:2] - goal[:2]))
        force = float(np.linalg.norm(wrench[:3]))
        info = {
            "contact": force > self.cfg.contact_threshold_n,
            "success": distance < self.cfg.success_radius_m,
            "distance": distance,
            "object_pos": obj.copy(),
            "goal_pos": np.asarray(goal, float).copy(),
            "ee_pos": self._ee.position.copy(),
            "wrench_norm": force,
            "step": self.step_count,
            "image_stamp": image.stamp,
        }
        return {"rgb": rgb, "wrench": wrench}, info

    def expert_action(self) -> np.ndarray:
        """Scripted pusher from the seen poses: get behind the object, then push it to the goal."""
        info, cfg = self.last_info, self.cfg
        if not info:
            raise RuntimeError("call reset() before expert_action()")
        ee, obj, goal = info["ee_pos"], info["object_pos"], info["goal_pos"]
        d = goal[:2] - obj[:2]
        u = d / max(np.linalg.norm(d), 1e-6)
        behind = obj[:2] - u * cfg.expert_standoff_m
        rel = ee[:2] - obj[:2]
        along = float(rel @ u)  # < 0: the hand is on the far side from the goal
        lateral = rel - along * u
        low = ee[2] < cfg.expert_push_height_m + 0.015
        if low and along < -0.4 * cfg.expert_standoff_m and np.linalg.norm(lateral) < 0.015:
            xy = ee[:2] + u * cfg.action_scale_m - lateral  # push, steering onto the line
            target = np.array([xy[0], xy[1], cfg.expert_push_height_m])
        elif np.linalg.norm(ee[:2] - behind) < 0.015:  # lined up behind: descend
            target = np.array([behind[0], behind[1], cfg.expert_push_height_m])
        elif ee[2] < cfg.expert_travel_height_m - 0.02 and np.linalg.norm(rel) < 0.12:
            target = np.array([ee[0], ee[1], cfg.expert_travel_height_m])  # lift clear first
        else:
            target = np.array([behind[0], behind[1], cfg.expert_travel_height_m])
        return np.clip((target - ee) / cfg.action_scale_m, -1.0, 1.0).astype(np.float32)

    def render(self) -> np.ndarray | None:
        return None if self._last_rgb is None else self._last_rgb.transpose(1, 2, 0)

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None
