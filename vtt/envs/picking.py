"""Picking: grasp a heavy block and lift it.

The reference benchmark's Picking-v0 (MiniTouch `Grasp` as the VTT authors registered it),
in our frame (table top z = 0; every reference height is +0.025 here):

* one cube, edge 5 cm x U(0.65, 0.80), mass U(7.5, 10) kg, friction 1, not rotated, white,
  resting uniformly in x 0.55..0.70, y -0.075..0.075; rebuilt each reset (its size varies);
* the hand starts where the reference's initial joint configuration puts it,
  (0.700, -0.029, 0.064), pointing down, fingers closed;
* actions (4): dx, dy, dz of the hand (6 cm at |a| = 1 from the measured hand, clamped to
  x 0.50..0.75, y -0.125..0.125, z 0.01..0.175) and a finger rate: the finger target is
  the current opening + a[3] * 7.5 mm (a[3] > 0 opens), within 0..4 cm; finger motor
  forces 350 / 400 N;
* reward: +25 when the cube's centre is above `lift_height` (0.1 m; reference 0.075 in
  its frame), which is success and ends the episode; otherwise, while the flange reads a
  raw (uncalibrated) force of `grasp_force` (-50 N) or less along its axis (a held cube
  pulls the hand down), 0.2 + 5 * (cube height in the reference's frame); else 0 within
  8 cm (xy) of the cube and -15 * xy distance beyond. The episode also ends, without
  reward, when the cube leaves the workspace's xy box;
* camera: the reference's (yaw 90, pitch -60, 0.7 m from a point below the workspace's
  centre, 60 degree field of view, near plane 0.26 m).

The reference's SLAC trainer drives only (dz, grip) and sends dx = dy = 0 once learning
starts (its random collection uses all four); here all four are the agent's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import FINGER_JOINTS, FINGER_LINKS, GRIPPER_OPEN, EnvConfig, PandaEnv

REF_Z = 0.025  # the reference's table top is 2.5 cm below its world origin; ours is at 0


@dataclass
class PickingConfig(EnvConfig):
    block_scale: tuple[float, float] = (0.65, 0.80)  # x the 5 cm cube, uniform
    block_mass: tuple[float, float] = (7.5, 10.0)  # kg, uniform
    block_friction: float = 1.0
    block_inertia: float = 1.0  # kg m^2 on each axis, the reference cube URDF's
    block_low: tuple[float, float] = (0.55, -0.075)  # xy box of the cube, m
    block_high: tuple[float, float] = (0.70, 0.075)
    lift_height: float = 0.075 + REF_Z  # success: cube centre above this height, m
    grasp_force: float = -50.0  # N, raw flange force along its axis that counts as holding
    finger_rate: float = 0.075  # m of finger target change per step at |a3| = 1
    finger_forces: tuple[float, float] = (350.0, 400.0)
    home_pos: tuple[float, float, float] = (0.700, -0.029, 0.039 + REF_Z)
    workspace_low: tuple[float, float, float] = (0.50, -0.125, -0.015 + REF_Z)
    workspace_high: tuple[float, float, float] = (0.75, 0.125, 0.15 + REF_Z)
    camera_target: tuple[float, float, float] = (0.625, 0.0, -0.2 + REF_Z)
    camera_ypr: tuple[float, float, float] | None = (90.0, -60.0, 0.0)
    camera_fov: float = 60.0
    camera_near: float = 0.26


class PickingEnv(PandaEnv):
    task = "picking"
    action_dim = 4
    config_cls = PickingConfig

    def _build_scene(self) -> None:
        for name in ("block_scale", "block_mass"):
            lo, hi = getattr(self.cfg, name)
            if lo > hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")

    def _reset_task(self, rng: np.random.Generator) -> None:
        cfg = self.cfg
        if cfg.randomize:
            xy = rng.uniform(cfg.block_low, cfg.block_high)
            scale = rng.uniform(*cfg.block_scale)
            mass = rng.uniform(*cfg.block_mass)
        else:
            xy = (np.asarray(cfg.block_low) + np.asarray(cfg.block_high)) / 2
            scale, mass = float(np.mean(cfg.block_scale)), float(np.mean(cfg.block_mass))
        half = 0.025 * float(scale)
        self.half = half
        self.block_mass = float(mass)
        self.block = self.spawn_box(
            (half, half, half), mass=float(mass), rgba=(0.95, 0.95, 0.95, 1),
            pos=(xy[0], xy[1], half), friction=cfg.block_friction, episode=True,
        )
        self.p.changeDynamics(self.block, -1, localInertiaDiagonal=(cfg.block_inertia,) * 3)
        self.gripper_target = 0.0  # the reference's initial finger joints are closed

    def _apply_action(self, action: np.ndarray) -> None:
        self.move_hand(action[:3])
        opening = self.finger_opening() + float(action[3]) * self.cfg.finger_rate
        self.gripper_target = float(np.clip(opening, 0.0, GRIPPER_OPEN))

    def block_pos(self) -> np.ndarray:
        return np.asarray(self.p.getBasePositionAndOrientation(self.block)[0])

    def raw_axial_force(self) -> float:
        """The flange force along its axis as the reference reads it (no weight removed)."""
        return float(self._wrench[2] + self._wrench_offset[2])

    def _task_info(self) -> dict[str, Any]:
        block, ee = self.block_pos(), self.ee_pos()
        lo, hi = self._ws_low, self._ws_high
        inside = lo[0] < block[0] < hi[0] and lo[1] < block[1] < hi[1]
        fingers = {c[3] for c in self.hand_contact_points(self.block, links=FINGER_LINKS)}
        return {
            "success": block[2] > self.cfg.lift_height,
            "failed": not inside,
            "block_pos": block,
            "lift": float(block[2] - self.half),
            "grasping": self.raw_axial_force() <= self.cfg.grasp_force,
            "finger_contacts": len(fingers),
            "xy_distance": float(np.linalg.norm(ee[:2] - block[:2])),
            "block_half": self.half,
            "object_contact": self.contact_during_action(self.block),
        }

    def _reward(self, info: dict[str, Any]) -> float:
        if info["success"]:
            return 0.0  # the base adds the +25
        if info["grasping"]:
            return 0.2 + 5.0 * (float(info["block_pos"][2]) - REF_Z)
        if info["xy_distance"] <= 0.08:
            return 0.0
        return -15.0 * info["xy_distance"]

    def expert_action(self) -> np.ndarray:
        """Open above the block, descend, close, lift once the grasp has settled."""
        ee, block = self.ee_pos(), self.block_pos()
        xy_err = block[:2] - ee[:2]
        grasp_z = max(self._ws_low[2], block[2] - 0.005)
        above = block[2] + self.half + 0.04
        if self._holding():
            goal, grip = np.array([ee[0], ee[1], self._ws_high[2]]), -1.0  # lift straight up
        elif np.linalg.norm(xy_err) > 0.006:
            z = max(ee[2], above)
            goal, grip = np.array([block[0], block[1], z]), 1.0
        elif ee[2] > grasp_z + 0.004:
            goal, grip = np.array([block[0], block[1], grasp_z]), 1.0
        else:
            goal, grip = np.array([block[0], block[1], grasp_z]), -1.0
        a = np.clip((goal - ee) / self.cfg.action_scale, -1, 1)
        return np.append(a, grip).astype(np.float32)

    def _holding(self) -> bool:
        """Both fingers on the block and the fingers no longer closing: a settled grasp."""
        fingers = {c[3] for c in self.hand_contact_points(self.block, links=FINGER_LINKS)}
        speed = max(abs(self.p.getJointState(self.robot, j)[1]) for j in FINGER_JOINTS)
        return len(fingers) == 2 and self.gripper_target < self.half and speed < 0.02
