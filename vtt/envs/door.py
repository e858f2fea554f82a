"""Door: open a cabinet door by its handle bar, past 0.58 rad.

The reference benchmark's Opening-v0 (MiniTouch `DoorEnv` as the VTT authors registered
it), in our frame (table top z = 0; every reference height is +0.025 here):

* scene: `assets/door.urdf`, the reference cabinet's door rebuilt from boxes at the same
  place and size: a 49 x 83.5 cm panel whose vertical hinge stands at (0.712, -0.486),
  its face at x = 0.70 looking at the robot, a full-height handle bar 2.7 cm out of the
  face near the free edge (y = -0.035 closed); a positive hinge angle swings the free
  edge towards the robot. Hinge friction 0.5 N m (the reference URDF's 0.496). The door's
  place is fixed, as the reference's; its opening varies: with `curriculum=True`
  (training, the default) it starts open U(0, 0.6) rad, with `curriculum=False`
  (evaluation) closed. Door and carcass colours are random (red, green uniform, blue 0 or
  1, as the reference draws them);
* the hand points along +x (horizontal, fingers opening along y) and starts where the
  reference's door joint configuration puts it, (0.599, 0.211, 0.071); its roll (the
  reference's euler (roll, pi/2, 0)) turns that pointing direction about the vertical;
* actions (5): dx, dy, dz of the hand (6 cm at |a| = 1 from the measured hand, clamped to
  x 0.50..0.75, y -0.20..0.20, z 0.125..0.175); grasp, discrete with hysteresis as the
  reference's: a[3] > 0.6 closes the fingers, a[3] < -0.6 opens them, in between keeps
  the state; wrist roll about the hand's axis, 0.3 rad per step at |a| = 1, within
  +-pi/4;
* reward: 10 * (hinge angle - 0.58) each step; success is hinge angle > 0.58: +25 and
  the episode ends;
* camera: the reference's, straight down from 0.7 m above (0.625, 0, 0.075), 60 degree
  field of view, near plane 1 cm.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import GRIPPER_OPEN, EnvConfig, PandaEnv

ASSET = os.path.join(os.path.dirname(__file__), "assets", "door.urdf")
HINGE = 0  # joint index of door_hinge in door.urdf
PANEL = 0  # link index of the panel (with its handle bar)
FRAME = -1
REF_Z = 0.025  # the reference's table top is 2.5 cm below its world origin; ours is at 0
# the handle bar's axis in the door's own frame (origin on the hinge axis, door closed)
HANDLE_LOCAL = np.array([-0.0235, 0.451])
# the reference's door arm joints (its DoorEnv.init_panda_joint_state)
DOOR_JOINTS = (-0.77, 1.50, 0.98, -2.18, 2.83, 1.66, -0.25)


@dataclass
class DoorConfig(EnvConfig):
    door_pos: tuple[float, float] = (0.712, -0.486)  # hinge axis on the table, m
    curriculum: bool = True  # training: start partly open; False (evaluation): closed
    initial_angle_range: tuple[float, float] = (0.0, 0.6)  # rad, training start angle
    success_angle: float = 0.58  # rad
    goal_angle: float = 0.58  # rad, the reward's target
    reward_scale: float = 10.0  # lambda
    hinge_friction: float = 0.496  # N m, a zero-speed velocity motor's force bound
    roll_scale: float = 0.3  # rad of wrist roll per step at |a| = 1
    roll_limit: float = np.pi / 4  # |roll| bound, rad
    grasp_threshold: float = 0.4  # a[3] > 1 - t closes, a[3] < -1 + t opens
    home_pos: tuple[float, float, float] = (0.599, 0.211, 0.046 + REF_Z)
    # x from 0.42, not the reference's 0.50: holding the bar, 0.58 rad needs the hand at
    # x = 0.44 (docs/ENVS.md)
    workspace_low: tuple[float, float, float] = (0.42, -0.20, 0.10 + REF_Z)
    workspace_high: tuple[float, float, float] = (0.75, 0.20, 0.15 + REF_Z)
    camera_target: tuple[float, float, float] = (0.625, 0.0, 0.05 + REF_Z)
    camera_ypr: tuple[float, float, float] | None = (0.0, -90.0, 0.0)
    camera_fov: float = 60.0
    camera_near: float = 0.01


class DoorEnv(PandaEnv):
    task = "door"
    action_dim = 5
    config_cls = DoorConfig
    rest_joints = DOOR_JOINTS
    pull_speed = 0.3  # the expert's pull, |a|: a faster pull tears the bar out of the fingers

    def _build_scene(self) -> None:
        cfg, p = self.cfg, self.p
        lo, hi = cfg.initial_angle_range
        if lo > hi:
            raise ValueError(f"initial_angle_range must be (low, high) with low <= high, "
                             f"got {(lo, hi)}")
        self.door = p.loadURDF(ASSET, (cfg.door_pos[0], cfg.door_pos[1], 0.0), useFixedBase=True)
        p.changeDynamics(self.door, PANEL, linearDamping=0.0, angularDamping=0.0,
                         lateralFriction=1.0)
        # joint friction: a velocity motor holding zero speed with a bounded force
        p.setJointMotorControl2(self.door, HINGE, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=cfg.hinge_friction)
        self.grasp_closed = False

    def _hand_orn(self, roll: float):
        """Pointing along +x, rolled about that axis by `roll` (the reference's euler)."""
        return self.p.getQuaternionFromEuler((roll, np.pi / 2, 0.0))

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
            door_rgb = np.array([rng.uniform(), rng.uniform(), float(rng.integers(0, 2))])
            frame_rgb = np.array([rng.uniform(), rng.uniform(), float(rng.integers(0, 2))])
        else:
            door_rgb, frame_rgb = np.array([0.65, 0.45, 0.25]), np.array([0.55, 0.55, 0.55])
        p.changeVisualShape(self.door, PANEL, rgbaColor=(*door_rgb, 1.0))
        p.changeVisualShape(self.door, FRAME, rgbaColor=(*frame_rgb, 1.0))
        self.door_rgb, self.frame_rgb = door_rgb, frame_rgb
        self.initial_angle = angle
        self.grasp_closed = False
        self.gripper_target = 0.0  # the reference's initial finger joints are closed
        self.roll_target = 0.0
        self._expert_phase = "approach"

    def _apply_action(self, action: np.ndarray) -> None:
        cfg = self.cfg
        self.move_hand(action[:3])
        if action[3] > 1.0 - cfg.grasp_threshold:
            self.grasp_closed = True
        elif action[3] < -1.0 + cfg.grasp_threshold:
            self.grasp_closed = False
        self.gripper_target = 0.0 if self.grasp_closed else GRIPPER_OPEN
        roll = self.roll_target + float(action[4]) * cfg.roll_scale
        self.roll_target = float(np.clip(roll, -cfg.roll_limit, cfg.roll_limit))

    # ------------------------------------------------------------------ state
    def hinge_angle(self) -> float:
        return float(self.p.getJointState(self.door, HINGE)[0])

    def set_hinge_angle(self, angle: float) -> None:
        """Put the door at `angle` rad, at rest (tests, demonstrations)."""
        self.p.resetJointState(self.door, HINGE, float(angle), 0.0)

    def handle_xy(self, angle: float | None = None) -> np.ndarray:
        """World xy of the handle bar's axis with the door at `angle` (default: now)."""
        angle = self.hinge_angle() if angle is None else angle
        c, s = np.cos(angle), np.sin(angle)
        x, y = HANDLE_LOCAL
        return np.asarray(self.cfg.door_pos) + np.array([c * x - s * y, s * x + c * y])

    def _task_info(self) -> dict[str, Any]:
        angle = self.hinge_angle()
        ee = self.ee_pos()
        return {
            "success": angle > self.cfg.success_angle,
            "hinge_angle": angle,
            "handle_distance": float(np.linalg.norm(ee[:2] - self.handle_xy(angle))),
            "handle_contact": self.in_hand_contact(self.door),
            "object_contact": self.contact_during_action(self.door),
            "grasp_closed": self.grasp_closed,
        }

    def _reward(self, info: dict[str, Any]) -> float:
        if info["success"]:
            return 0.0  # the base adds the +25
        return -self.cfg.reward_scale * max(self.cfg.goal_angle - info["hinge_angle"], 0.0)

    # ------------------------------------------------------------------ expert
    def expert_action(self) -> np.ndarray:
        """Straddle the handle bar from in front, close, pull it round the hinge at speed,
        and let go when the hand reaches the workspace's near edge: the door swings on.

        Phases: approach (in front of the bar, fingers open), insert (forward onto the
        bar), grasp (close for two steps), pull (towards a point further along the bar's
        arc), release (open and back off). If the bar slips out of the fingers, start over.
        """
        ee = self.ee_pos()
        angle = self.hinge_angle()
        bar = self.handle_xy(angle)
        normal = np.array([-np.cos(angle), -np.sin(angle)])  # the face's outward normal
        z = 0.5 * (self._ws_low[2] + self._ws_high[2])
        err = float(np.linalg.norm(ee[:2] - bar))
        phase = self._expert_phase
        if phase in ("grasp", "pull") and err > 0.03:
            phase = "approach"  # lost the handle
        if phase == "approach":
            pre = bar + normal * 0.03
            square = abs(self.roll_target + angle) < 0.05
            if np.linalg.norm(ee[:2] - pre) < 0.01 and abs(ee[2] - z) < 0.01 and square:
                phase = "insert"
        if phase == "insert" and (err < 0.006 or (self.last_substeps >= self.cfg.max_substeps
                                                  and err < 0.02)):
            phase, self._grasp_steps = "grasp", 0
        if phase == "grasp":
            self._grasp_steps += 1
            if self._grasp_steps > 2:
                phase = "pull"
        if phase == "pull" and ee[0] < self._ws_low[0] + 0.01:
            phase = "release"
        self._expert_phase = phase
        grasp, speed = -1.0, 1.0
        if phase == "approach":
            pre = bar + normal * 0.03
            goal = np.array([pre[0], pre[1], z])
        elif phase == "insert":
            goal = np.array([bar[0], bar[1], z])
        elif phase == "grasp":
            goal, grasp = np.array([bar[0], bar[1], z]), 1.0
        elif phase == "pull":
            ahead = self.handle_xy(angle + 0.25)
            goal, grasp = np.array([ahead[0], ahead[1], z]), 1.0
            speed = self.pull_speed
        else:
            goal = np.array([ee[0], ee[1] + 0.03, z])
        move = np.clip((goal - ee) / self.cfg.action_scale, -speed, speed)
        # roll turns the hand's pointing direction about the vertical: keep it square to
        # the panel (pointing along the face's inward normal, (cos a, sin a) = roll -a)
        want = float(np.clip(-angle, -self.cfg.roll_limit, self.cfg.roll_limit))
        roll = np.clip((want - self.roll_target) / self.cfg.roll_scale, -1.0, 1.0)
        return np.array([*move, grasp, roll], np.float32)
