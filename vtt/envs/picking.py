"""Picking: grasp a block and lift it.

Actions (4): dx, dy, dz of the hand and grip g in [-1, 1] (absolute: -1 fully open, +1
closed; the per-finger opening target is 0.04 * (1 - g) / 2 m). Each episode randomises
the block's position, yaw, mass and size. The block is rebuilt at each reset (its size
changes), as an episode body of the base env.
Reward each step: -lambda * (xy distance hand-block), +1 while grasping (both fingers on
the block and the block off the table, so the flange carries its weight: a downward
wrench), and +25 when the block is lifted `lift_height` above its resting height, which
is success and ends the episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import FINGER_JOINTS, FINGER_LINKS, GRIPPER_OPEN, EnvConfig, PandaEnv


@dataclass
class PickingConfig(EnvConfig):
    block_half: tuple[float, float] = (0.018, 0.026)  # half edge of the cube, m, uniform
    block_mass: tuple[float, float] = (0.05, 0.3)  # kg, uniform
    block_low: tuple[float, float] = (0.42, -0.15)  # xy box of the block, m
    block_high: tuple[float, float] = (0.62, 0.15)
    lift_height: float = 0.08  # success: block centre this far above its resting height, m
    distance_weight: float = 1.0  # lambda
    grasp_bonus: float = 1.0


class PickingEnv(PandaEnv):
    task = "picking"
    action_dim = 4
    config_cls = PickingConfig

    def _reset_task(self, rng: np.random.Generator) -> None:
        cfg = self.cfg
        if cfg.randomize:
            xy = rng.uniform(cfg.block_low, cfg.block_high)
            yaw = rng.uniform(-np.pi / 6, np.pi / 6)
            half = rng.uniform(*cfg.block_half)
            mass = rng.uniform(*cfg.block_mass)
        else:
            xy, yaw = np.array([0.55, 0.0]), 0.0
            half, mass = float(np.mean(cfg.block_half)), float(np.mean(cfg.block_mass))
        self.half = float(half)
        self.block_mass = float(mass)
        self.block = self.spawn_box(
            (half, half, half), mass=float(mass), rgba=(0.1, 0.3, 0.85, 1),
            pos=(xy[0], xy[1], half), orn=self.p.getQuaternionFromEuler((0, 0, yaw)),
            friction=1.0, episode=True,
        )
        self.gripper_target = GRIPPER_OPEN

    def _apply_action(self, action: np.ndarray) -> None:
        self.move_hand(action[:3])
        self.gripper_target = GRIPPER_OPEN * (1.0 - float(action[3])) / 2.0

    def block_pos(self) -> np.ndarray:
        return np.asarray(self.p.getBasePositionAndOrientation(self.block)[0])

    def grasping(self) -> bool:
        fingers = {c[3] for c in self.hand_contact_points(self.block, links=FINGER_LINKS)}
        on_table = len(self.p.getContactPoints(bodyA=self.block, bodyB=self.table)) > 0
        return len(fingers) == 2 and not on_table

    def _task_info(self) -> dict[str, Any]:
        block, ee = self.block_pos(), self.ee_pos()
        lift = float(block[2] - self.half)
        return {
            "success": lift > self.cfg.lift_height,
            "block_pos": block,
            "lift": lift,
            "grasping": self.grasping(),
            "xy_distance": float(np.linalg.norm(ee[:2] - block[:2])),
            "block_half": self.half,
        }

    def _reward(self, info: dict[str, Any]) -> float:
        r = -self.cfg.distance_weight * info["xy_distance"]
        if info["grasping"]:
            r += self.cfg.grasp_bonus
        return r

    def expert_action(self) -> np.ndarray:
        """Open above the block, descend, close, lift."""
        ee, block = self.ee_pos(), self.block_pos()
        xy_err = block[:2] - ee[:2]
        grasp_z = max(0.012, block[2] - 0.005)
        if self._holding():
            goal, grip = np.array([ee[0], ee[1], 0.25]), 1.0  # lift straight up
        elif np.linalg.norm(xy_err) > 0.008:
            z = ee[2] if ee[2] > block[2] + self.half + 0.05 else block[2] + self.half + 0.07
            goal, grip = np.array([block[0], block[1], z]), -1.0
        elif ee[2] > grasp_z + 0.008:
            goal, grip = np.array([block[0], block[1], grasp_z]), -1.0
        else:
            goal, grip = np.array([block[0], block[1], grasp_z]), 1.0
        a = np.clip((goal - ee) / self.cfg.action_scale, -1, 1)
        return np.append(a, grip).astype(np.float32)

    def _holding(self) -> bool:
        """Both fingers on the block and the fingers no longer closing: a settled grasp."""
        fingers = {c[3] for c in self.hand_contact_points(self.block, links=FINGER_LINKS)}
        speed = max(abs(self.p.getJointState(self.robot, j)[1]) for j in FINGER_JOINTS)
        return len(fingers) == 2 and self.gripper_target < 0.01 and speed < 0.02
