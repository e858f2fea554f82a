"""Door: open a hinged door by its handle, past 0.58 rad.

Scene: `assets/door.urdf` (a frame, a panel on a vertical revolute hinge with damping and
friction, and a vertical handle post) stands on the robot's left (+y), its face looking
at the robot's centre line (-y), hinge at the end nearer the robot. Opening swings the
free edge towards -y. The hand starts rolled a quarter turn so the fingers close along
the closed panel; a hand pointing down pinches the post from above.

Actions (5): dx, dy, dz of the hand; grasp (> 0 closes the fingers, <= 0 opens them);
wrist roll (rate, `roll_scale` rad per step at |a| = 1, about the vertical).
Each episode randomises the door and frame colours and jitters the hand's start (up to
`hand_start_noise` per axis); with `curriculum=True` (training, the default) the door starts
partly open, uniform in `initial_angle_range`; `curriculum=False` (evaluation) starts it
closed.
Reward: -reward_scale * (goal_angle - hinge_angle) each step until open; success is
hinge angle > `success_angle` (0.58 rad): +25 and the episode ends.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import GRIPPER_OPEN, EnvConfig, PandaEnv

ASSET = os.path.join(os.path.dirname(__file__), "assets", "door.urdf")
HINGE = 0  # joint index of door_hinge in door.urdf
PANEL, HANDLE = 0, 1  # link indices
FRAME = -1
# the handle post in the door's own frame (origin on the hinge axis, at the table top)
POST_LOCAL = np.array([-0.07, -0.265])
POST_Z = (0.14, 0.25)  # bottom and top of the post, m
BASE_ROLL = np.pi / 2  # fingers close along the closed panel


@dataclass
class DoorConfig(EnvConfig):
    door_pos: tuple[float, float] = (0.40, 0.20)  # hinge axis on the table, m
    door_yaw: float = np.pi / 2  # door frame yaw: its face looks along -y
    curriculum: bool = True  # training: start partly open; False (evaluation): closed
    initial_angle_range: tuple[float, float] = (0.0, 0.3)  # rad, training start angle
    success_angle: float = 0.58  # rad
    goal_angle: float = 0.58  # rad, the reward's target
    reward_scale: float = 10.0  # lambda
    hinge_damping: float = 0.5  # N m s / rad
    hinge_friction: float = 0.3  # N m, a velocity motor's force bound
    roll_scale: float = 0.1  # rad of wrist roll per step at |a| = 1
    roll_range: tuple[float, float] = (-1.2, 0.5)  # roll limits relative to the start, rad
    home_pos: tuple[float, float, float] = (0.55, 0.0, 0.25)
    hand_start_noise: float = 0.03  # m, uniform jitter of the start position per axis
    camera_eye: tuple[float, float, float] = (1.15, -0.15, 0.6)  # sees the door's face
    camera_target: tuple[float, float, float] = (0.5, 0.1, 0.12)


class DoorEnv(PandaEnv):
    task = "door"
    action_dim = 5
    config_cls = DoorConfig

    def _build_scene(self) -> None:
        cfg, p = self.cfg, self.p
        for name in ("initial_angle_range", "roll_range"):
            lo, hi = getattr(cfg, name)
            if lo > hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")
        orn = p.getQuaternionFromEuler((0, 0, cfg.door_yaw))
        self.door = p.loadURDF(ASSET, (cfg.door_pos[0], cfg.door_pos[1], 0.0), orn,
                               useFixedBase=True)
        p.changeDynamics(self.door, PANEL, jointDamping=cfg.hinge_damping, linearDamping=0.0,
                         angularDamping=0.0)
        p.changeDynamics(self.door, HANDLE, lateralFriction=1.0)
        # joint friction: a velocity motor holding zero speed with a bounded force
        p.setJointMotorControl2(self.door, HINGE, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=cfg.hinge_friction)

    def _reset_task(self, rng: np.random.Generator) -> None:
        cfg, p = self.cfg, self.p
        if cfg.curriculum and cfg.randomize:
            angle = float(rng.uniform(*cfg.initial_angle_range))
        elif cfg.curriculum:
            angle = float(np.mean(cfg.initial_angle_range))
        else:
            angle = 0.0
        p.resetJointState(self.door, HINGE, angle, 0.0)
        if cfg.randomize:
            door_rgb, frame_rgb = rng.uniform(0.0, 1.0, 3), rng.uniform(0.0, 1.0, 3)
        else:
            door_rgb, frame_rgb = np.array([0.65, 0.45, 0.25]), np.array([0.55, 0.55, 0.55])
        p.changeVisualShape(self.door, PANEL, rgbaColor=(*door_rgb, 1.0))
        p.changeVisualShape(self.door, FRAME, rgbaColor=(*frame_rgb, 1.0))
        self.door_rgb, self.frame_rgb = door_rgb, frame_rgb
        self.initial_angle = angle
        self.gripper_target = GRIPPER_OPEN
        self.roll_target = BASE_ROLL
        self._expert_phase = "approach"

    def _initial_hand_pos(self, rng: np.random.Generator) -> np.ndarray:
        home = np.asarray(self.cfg.home_pos, np.float64)
        if not self.cfg.randomize:
            return home
        return home + rng.uniform(-1.0, 1.0, 3) * self.cfg.hand_start_noise

    def _apply_action(self, action: np.ndarray) -> None:
        self.move_hand(action[:3])
        self.gripper_target = 0.0 if action[3] > 0 else GRIPPER_OPEN
        lo, hi = self.cfg.roll_range
        roll = self.roll_target + float(action[4]) * self.cfg.roll_scale
        self.roll_target = float(np.clip(roll, BASE_ROLL + lo, BASE_ROLL + hi))

    # ------------------------------------------------------------------ state
    def hinge_angle(self) -> float:
        return float(self.p.getJointState(self.door, HINGE)[0])

    def set_hinge_angle(self, angle: float) -> None:
        """Put the door at `angle` rad, at rest (tests, demonstrations)."""
        self.p.resetJointState(self.door, HINGE, float(angle), 0.0)

    def post_xy(self, angle: float | None = None) -> np.ndarray:
        """World xy of the handle post's axis with the door at `angle` (default: now)."""
        angle = self.hinge_angle() if angle is None else angle
        # the hinge turns about -z: the panel's yaw is door_yaw - angle
        yaw = self.cfg.door_yaw - angle
        c, s = np.cos(yaw), np.sin(yaw)
        x, y = POST_LOCAL
        return np.asarray(self.cfg.door_pos) + np.array([c * x - s * y, s * x + c * y])

    def _task_info(self) -> dict[str, Any]:
        angle = self.hinge_angle()
        ee = self.ee_pos()
        return {
            "success": angle > self.cfg.success_angle,
            "hinge_angle": angle,
            "handle_distance": float(np.linalg.norm(ee[:2] - self.post_xy(angle))),
            "handle_contact": self.in_hand_contact(self.door),
        }

    def _reward(self, info: dict[str, Any]) -> float:
        if info["success"]:
            return 0.0
        return -self.cfg.reward_scale * max(self.cfg.goal_angle - info["hinge_angle"], 0.0)

    # ------------------------------------------------------------------ expert
    def expert_action(self) -> np.ndarray:
        """Pinch the post from above, then walk it round the hinge while rolling the wrist.

        Phases: approach (above the post, fingers open, wrist rolled to the panel), descend,
        grasp (close for a few steps), pull (aim at the post's position a little further
        along its arc). If the post slips out of the fingers, start over from above.
        """
        cfg = self.cfg
        ee = self.ee_pos()
        angle = self.hinge_angle()
        post = self.post_xy(angle)
        grasp_z, above_z = POST_Z[1] - 0.03, POST_Z[1] + 0.05
        xy_err = float(np.linalg.norm(ee[:2] - post))
        phase = self._expert_phase
        if phase in ("grasp", "pull") and xy_err > 0.025:
            phase = "approach"  # lost the handle
        if phase == "approach" and xy_err < 0.006 and abs(ee[2] - above_z) < 0.015:
            phase = "descend"
        if phase == "descend" and xy_err > 0.012:
            phase = "approach"
        if phase == "descend" and abs(ee[2] - grasp_z) < 0.006:
            phase, self._grasp_steps = "grasp", 0
        if phase == "grasp":
            self._grasp_steps += 1
            if self._grasp_steps > 3:
                phase = "pull"
        self._expert_phase = phase
        grasp, speed = -1.0, 1.0
        if phase == "approach":
            goal = np.array([post[0], post[1], max(above_z, ee[2]) if xy_err > 0.03 else above_z])
        elif phase == "descend":
            goal, speed = np.array([post[0], post[1], grasp_z]), 0.5
        elif phase == "grasp":
            goal, grasp = np.array([post[0], post[1], grasp_z]), 1.0
        else:
            ahead = self.post_xy(angle + 0.08)
            goal, grasp, speed = np.array([ahead[0], ahead[1], grasp_z]), 1.0, 0.6
        move = np.clip((goal - ee) / cfg.action_scale, -speed, speed)
        roll = np.clip((BASE_ROLL - angle - self.roll_target) / cfg.roll_scale, -1.0, 1.0)
        return np.array([*move, grasp, roll], np.float32)
