"""Pushing: push a heavy block onto a grey visual-only target with the closed gripper.

The reference benchmark's Pushing-v0 (MiniTouch `MoveCubeEasy` as the VTT authors
registered it), in our frame, whose table top is z = 0 (the reference's is 2.5 cm below its
origin, so every reference height is +0.025 here):

* the block (5 cm cube, 45..55 kg, friction 1, inertia 1 kg m^2 as in the reference's cube
  URDF, not rotated) starts uniformly in x 0.30..0.35, y 0.00..0.05;
* the target (a 5 cm visual-only grey cube, its centre 3 cm above the table) lies
  0.10..0.20 m from the block in a uniformly random direction;
* the hand (fingers closed) starts 0.12..0.14 m from the block on the far side from the
  target (on the target-block line, behind the block), at the block's start height;
* actions (3): dx, dy, dz of the hand, 6 cm at |a| = 1, from the measured hand position,
  clamped to x 0.10..0.55, y -0.20..0.25, z 0.025..0.06 (the hand cannot leave the
  block's height band, so it cannot lift over the block);
* success: the block centre within `success_distance` (7.7 cm, 3-D) of the target centre:
  +25 and the episode ends; the episode also ends, without reward, when the block leaves
  the workspace's xy box; reward otherwise 0 (or with `shaped_reward=True`
  -(block-target distance) - 0.5 * (hand-block distance));
* camera: the reference's (yaw 90, pitch -60, 0.7 m from a point below the workspace's
  centre, 60 degree field of view, near plane 0.26 m).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import EnvConfig, PandaEnv

REF_Z = 0.025  # the reference's table top is 2.5 cm below its world origin; ours is at 0


@dataclass
class PushingConfig(EnvConfig):
    block_half: float = 0.025  # half edge of the cube, m
    block_mass: tuple[float, float] = (45.0, 55.0)  # kg, uniform (reference: 45..55)
    block_friction: float = 1.0
    block_inertia: float = 1.0  # kg m^2 on each axis, the reference cube URDF's
    block_low: tuple[float, float] = (0.30, 0.00)  # xy box of the block's start, m
    block_high: tuple[float, float] = (0.35, 0.05)
    target_distance: tuple[float, float] = (0.10, 0.20)  # block start to target, m
    hand_distance: tuple[float, float] = (0.12, 0.14)  # hand start behind the block, m
    target_height: float = 0.005 + REF_Z  # target cube centre above the table, m
    success_distance: float = 0.077  # m, 3-D block centre to target centre
    shaped_reward: bool = False
    workspace_low: tuple[float, float, float] = (0.10, -0.20, 0.0 + REF_Z)
    workspace_high: tuple[float, float, float] = (0.55, 0.25, 0.035 + REF_Z)
    camera_target: tuple[float, float, float] = (0.325, 0.025, -0.2 + REF_Z)
    camera_ypr: tuple[float, float, float] | None = (90.0, -60.0, 0.0)
    camera_fov: float = 60.0
    camera_near: float = 0.26


class PushingEnv(PandaEnv):
    task = "pushing"
    action_dim = 3
    config_cls = PushingConfig

    def _build_scene(self) -> None:
        cfg, p = self.cfg, self.p
        for name in ("block_mass", "target_distance", "hand_distance"):
            lo, hi = getattr(cfg, name)
            if lo > hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")
        h = cfg.block_half
        self.block = self.spawn_box((h, h, h), mass=50.0, rgba=(0.95, 0.95, 0.95, 1),
                                    pos=(0.325, 0.025, h), friction=cfg.block_friction)
        p.changeDynamics(self.block, -1, localInertiaDiagonal=(cfg.block_inertia,) * 3)
        self.target = self.spawn_visual_box((h, h, h), (0.7, 0.7, 0.7, 1),
                                            pos=(0.325, 0.175, cfg.target_height))
        self._hand_start = np.array([0.325, -0.105, h + 0.02])

    def _reset_task(self, rng: np.random.Generator) -> None:
        cfg, p = self.cfg, self.p
        if cfg.randomize:
            block = rng.uniform(cfg.block_low, cfg.block_high)
            angle = rng.uniform(0.0, 2 * np.pi)
            dist = rng.uniform(*cfg.target_distance)
            hand_dist = rng.uniform(*cfg.hand_distance)
            mass = rng.uniform(*cfg.block_mass)
        else:
            block = (np.asarray(cfg.block_low) + np.asarray(cfg.block_high)) / 2
            angle, mass = np.pi / 2, float(np.mean(cfg.block_mass))
            dist, hand_dist = float(np.mean(cfg.target_distance)), float(np.mean(cfg.hand_distance))
        u = np.array([np.cos(angle), np.sin(angle)])
        target = block + dist * u
        h = cfg.block_half
        p.resetBasePositionAndOrientation(self.block, (block[0], block[1], h), (0, 0, 0, 1))
        p.changeDynamics(self.block, -1, mass=float(mass))
        p.resetBasePositionAndOrientation(self.target, (target[0], target[1], cfg.target_height),
                                          (0, 0, 0, 1))
        hand = block - hand_dist * u  # behind the block, on the target-block line
        # the reference starts the hand at the block's spawn height (2 cm above its origin)
        self._hand_start = np.array([hand[0], hand[1], 0.02 + REF_Z])
        self.block_mass = float(mass)
        self.target_angle = float(angle)
        self.gripper_target = 0.0

    def _initial_hand_pos(self, rng: np.random.Generator) -> np.ndarray:
        return self._hand_start.copy()

    def _apply_action(self, action: np.ndarray) -> None:
        self.move_hand(action[:3])
        self.gripper_target = 0.0  # the reference appends a closing finger action (-0.3)

    def block_pos(self) -> np.ndarray:
        return np.asarray(self.p.getBasePositionAndOrientation(self.block)[0])

    def target_pos(self) -> np.ndarray:
        return np.asarray(self.p.getBasePositionAndOrientation(self.target)[0])

    def _task_info(self) -> dict[str, Any]:
        block, target = self.block_pos(), self.target_pos()
        dist = float(np.linalg.norm(block - target))
        lo, hi = self._ws_low, self._ws_high
        inside = lo[0] < block[0] < hi[0] and lo[1] < block[1] < hi[1]
        return {
            "success": dist < self.cfg.success_distance,
            "failed": not inside,
            "block_pos": block,
            "target_pos": target,
            "block_target_distance": dist,
            "hand_block_distance": float(np.linalg.norm(self.ee_pos() - block)),
            "object_contact": self.contact_during_action(self.block),
        }

    def _reward(self, info: dict[str, Any]) -> float:
        if not self.cfg.shaped_reward:
            return 0.0
        return -info["block_target_distance"] - 0.5 * info["hand_block_distance"]

    def expert_action(self) -> np.ndarray:
        """Push along the block->target line from behind, steering back onto the line; if
        the hand is not behind the block, go round it (the hand cannot lift over it)."""
        ee, block, target = self.ee_pos(), self.block_pos(), self.target_pos()
        d = target[:2] - block[:2]
        u = d / max(np.linalg.norm(d), 1e-6)
        n = np.array([-u[1], u[0]])
        rel = ee[:2] - block[:2]
        along, perp = float(rel @ u), float(rel @ n)
        h = self.cfg.block_half
        z = self._ws_low[2]
        contact_along = -(h + 0.012)  # the closed fingers' half width in front of the grasp point
        if along < -h and abs(perp) < 0.015:
            # behind and on the line: advance towards the block (then with it), steering
            # the contact point back onto the line through the block centre
            step = min(0.03, max(0.005, float(np.linalg.norm(d)) - 0.03))
            goal_xy = block[:2] + u * (contact_along + step)
            goal = np.array([goal_xy[0], goal_xy[1], z])
        elif along < -h - 0.03:
            # behind but off the line: slide sideways onto it
            pre = block[:2] + u * min(along, -h - 0.04)
            goal = np.array([pre[0], pre[1], z])
        else:
            # beside or in front of the block: go round it, keeping clear by 8 cm
            side = 1.0 if perp >= 0 else -1.0
            way = block[:2] + n * side * 0.08 + u * min(along - 0.03, -h - 0.05)
            goal = np.array([way[0], way[1], z])
        return np.clip((goal - ee) / self.cfg.action_scale, -1, 1).astype(np.float32)
