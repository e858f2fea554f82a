"""Pushing: push a block onto a grey visual-only target with the closed gripper.

Actions (3): dx, dy, dz of the hand; the fingers stay closed. Each episode randomises the
block's position, yaw and mass and the target's position (at least `min_separation` away).
Success: the block's centre within `success_distance` (7.7 cm) of the target's, in the
table plane; +25 and the episode ends. Reward otherwise 0, or with `shaped_reward=True`
-(block-target distance) - 0.5 * (hand-block distance) each step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import EnvConfig, PandaEnv


@dataclass
class PushingConfig(EnvConfig):
    block_half: float = 0.025  # half edge of the cube, m
    block_mass: tuple[float, float] = (0.1, 0.5)  # kg, uniform
    block_low: tuple[float, float] = (0.42, -0.15)  # xy box of the block's start, m
    block_high: tuple[float, float] = (0.62, 0.15)
    target_low: tuple[float, float] = (0.40, -0.22)  # xy box of the target, m
    target_high: tuple[float, float] = (0.68, 0.22)
    min_separation: float = 0.15  # block start to target, m
    success_distance: float = 0.077  # m
    shaped_reward: bool = False


class PushingEnv(PandaEnv):
    task = "pushing"
    action_dim = 3
    config_cls = PushingConfig

    def _build_scene(self) -> None:
        h = self.cfg.block_half
        self.block = self.spawn_box((h, h, h), mass=0.3, rgba=(0.85, 0.15, 0.1, 1),
                                    pos=(0.5, 0.0, h), friction=0.5)
        self.target = self.spawn_visual_box((0.04, 0.04, 0.001), (0.5, 0.5, 0.5, 1),
                                            pos=(0.6, 0.1, 0.001))

    def _reset_task(self, rng: np.random.Generator) -> None:
        cfg, p = self.cfg, self.p
        if cfg.randomize:
            block = rng.uniform(cfg.block_low, cfg.block_high)
            yaw = rng.uniform(-np.pi / 4, np.pi / 4)
            mass = rng.uniform(*cfg.block_mass)
            for _ in range(100):
                target = rng.uniform(cfg.target_low, cfg.target_high)
                if np.linalg.norm(target - block) >= cfg.min_separation:
                    break
        else:
            block, yaw, mass = np.array([0.5, -0.05]), 0.0, float(np.mean(cfg.block_mass))
            target = np.array([0.6, 0.1])
        p.resetBasePositionAndOrientation(self.block, (block[0], block[1], cfg.block_half),
                                          p.getQuaternionFromEuler((0, 0, yaw)))
        p.changeDynamics(self.block, -1, mass=float(mass))
        p.resetBasePositionAndOrientation(self.target, (target[0], target[1], 0.001),
                                          (0, 0, 0, 1))
        self.block_mass = float(mass)
        self.gripper_target = 0.0
        self._push_phase = "approach"

    def _apply_action(self, action: np.ndarray) -> None:
        self.move_hand(action[:3])
        self.gripper_target = 0.0

    def block_pos(self) -> np.ndarray:
        return np.asarray(self.p.getBasePositionAndOrientation(self.block)[0])

    def target_pos(self) -> np.ndarray:
        return np.asarray(self.p.getBasePositionAndOrientation(self.target)[0])

    def _task_info(self) -> dict[str, Any]:
        block, target = self.block_pos(), self.target_pos()
        dist = float(np.linalg.norm(block[:2] - target[:2]))
        return {
            "success": dist < self.cfg.success_distance,
            "block_pos": block,
            "target_pos": target,
            "block_target_distance": dist,
            "hand_block_distance": float(np.linalg.norm(self.ee_pos() - block)),
        }

    def _reward(self, info: dict[str, Any]) -> float:
        if not self.cfg.shaped_reward:
            return 0.0
        return -info["block_target_distance"] - 0.5 * info["hand_block_distance"]

    def expert_action(self) -> np.ndarray:
        """Go behind the block on the block->target line, low, then push along the line."""
        ee, block, target = self.ee_pos(), self.block_pos(), self.target_pos()
        d = target[:2] - block[:2]
        u = d / max(np.linalg.norm(d), 1e-6)
        n = np.array([-u[1], u[0]])
        rel = ee[:2] - block[:2]
        along, perp = float(rel @ u), float(rel @ n)
        push_z, safe_z = 0.02, 0.09
        behind = -(self.cfg.block_half + 0.03)
        on_line = abs(perp) < 0.012 and along < -self.cfg.block_half + 0.005
        if on_line and ee[2] < push_z + 0.02:
            # push: advance along u, steering back onto the line through the block centre
            goal_xy = ee[:2] + u * 0.03 - n * perp
            goal = np.array([goal_xy[0], goal_xy[1], push_z])
        else:
            pre = block[:2] + u * behind
            if np.linalg.norm(ee[:2] - pre) < 0.01:
                goal = np.array([pre[0], pre[1], push_z])
            elif ee[2] < safe_z - 0.02 and np.linalg.norm(rel) < 0.09:
                goal = np.array([ee[0], ee[1], safe_z])  # lift clear of the block first
            else:
                goal = np.array([pre[0], pre[1], max(ee[2], safe_z) if
                                 np.linalg.norm(rel) < 0.09 else safe_z])
        return np.clip((goal - ee) / self.cfg.action_scale, -1, 1).astype(np.float32)
