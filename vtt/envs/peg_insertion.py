"""Peg insertion: put the square peg held in the gripper into the hole of a block.

The reference benchmark's Inserting-v0 (MiniTouch `Insertion`, the VTT authors' own task),
in our frame (table top z = 0; every reference height is +0.025 here), with our own peg and
hole (the reference's are STL meshes):

* scene: `assets/peg.urdf` (24 mm square peg, 100 mm long) held by the fingers and fixed to
  the hand by a constraint, so it cannot slip or turn in the grasp (collisions between the
  peg and the hand are off, the fingers close on it for show); `assets/peg_hole.urdf`
  (a 50 mm high block with a 30 mm square hole: 3 mm clearance each side) fixed at the
  reference's place, (0.525, 0);
* each episode randomises the peg and hole colours (red, green uniform, blue 0 or 1, as
  the reference draws them) and the hand's start: x U(0.325, 0.725), y U(-0.2, 0.2),
  z 0.175 (the reference's; partly outside the workspace, the first action brings the
  target back in);
* actions (3): dx, dy, dz of the hand, 6 cm at |a| = 1 from the measured hand, clamped to
  x 0.40..0.65, y -0.10..0.10, z 0.025..0.225;
* reward (the reference's shape): with the peg's xy within `align_tolerance` (5.8 cm) of
  the hole, 1 * (z_max - z), z the peg top's height in the reference's frame and z_max
  0.2; otherwise 5 * (0.058 - xy error) (negative). Success: the peg's bottom deeper than
  `insert_depth` inside the hole with xy error below `success_tolerance`: +25, episode ends;
* camera: the reference's (yaw 90, pitch -60, 0.7 m from a point below the hole, 60
  degree field of view, near plane 0.26 m).

`info["contact"]`: the peg or the hand touching anything but each other.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import EE_LINK, HAND_LINKS, EnvConfig, PandaEnv

ASSETS = os.path.join(os.path.dirname(__file__), "assets")
PEG_HALF = (0.012, 0.012, 0.05)  # half extents of the peg, m
HOLE_TOP = 0.05  # height of the hole block, m
HOLE_HALF_WIDTH = 0.015  # the hole is 30 mm square
GRASP_OFFSET = 0.035  # peg centre below the grasp point, m (fingers hold its top 30 mm)
HAND_LINK = 8
REF_Z = 0.025  # the reference's table top is 2.5 cm below its world origin; ours is at 0


@dataclass
class PegInsertionConfig(EnvConfig):
    hole_low: tuple[float, float] = (0.525, 0.0)  # xy box of the hole's centre, m (fixed,
    hole_high: tuple[float, float] = (0.525, 0.0)  # as the reference's)
    start_low: tuple[float, float, float] = (0.325, -0.20, 0.15 + REF_Z)  # hand start box, m
    start_high: tuple[float, float, float] = (0.725, 0.20, 0.15 + REF_Z)
    align_tolerance: float = 0.058  # m, xy error under which the depth term is paid (ref)
    z_max: float = 0.2  # m, the reference's insertion reward's top
    success_tolerance: float = 0.005  # m
    insert_depth: float = 0.04  # m below the hole top (the hole is 0.05 deep)
    finger_forces: tuple[float, float] = (400.0, 400.0)
    workspace_low: tuple[float, float, float] = (0.40, -0.10, 0.0 + REF_Z)
    workspace_high: tuple[float, float, float] = (0.65, 0.10, 0.2 + REF_Z)
    home_pos: tuple[float, float, float] = (0.525, 0.0, 0.15 + REF_Z)
    camera_target: tuple[float, float, float] = (0.525, 0.0, -0.2 + REF_Z)
    camera_ypr: tuple[float, float, float] | None = (90.0, -60.0, 0.0)
    camera_fov: float = 60.0
    camera_near: float = 0.26


class PegInsertionEnv(PandaEnv):
    task = "peg_insertion"
    action_dim = 3
    config_cls = PegInsertionConfig

    def _build_scene(self) -> None:
        cfg, p = self.cfg, self.p
        for low, high in ((cfg.hole_low, cfg.hole_high), (cfg.start_low, cfg.start_high)):
            if any(lo > hi for lo, hi in zip(low, high, strict=True)):
                raise ValueError(f"box low {low} must be <= high {high} in every axis")
        self.hole = p.loadURDF(os.path.join(ASSETS, "peg_hole.urdf"), (0.5, 0.0, 0.0),
                               useFixedBase=True)
        # the peg rides in the hand: place the hand, put the peg between the fingers, fix it
        self._place_hand(np.asarray(cfg.home_pos, np.float64), PEG_HALF[0], 0.0)
        self.peg = p.loadURDF(os.path.join(ASSETS, "peg.urdf"), self._peg_pose()[0])
        for link in (*HAND_LINKS, EE_LINK):
            p.setCollisionFilterPair(self.robot, self.peg, link, -1, 0)
        # constraint frames are relative to the link's centre of mass, not its URDF frame
        com_pos, com_orn = p.getLinkState(self.robot, HAND_LINK)[:2]
        inv_pos, inv_orn = p.invertTransform(com_pos, com_orn)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, *self._peg_pose())
        self.grip = p.createConstraint(
            self.robot, HAND_LINK, self.peg, -1, p.JOINT_FIXED, (0, 0, 0),
            parentFramePosition=rel_pos, childFramePosition=(0, 0, 0),
            parentFrameOrientation=rel_orn, childFrameOrientation=(0, 0, 0, 1))
        p.changeConstraint(self.grip, maxForce=300.0)

    def _peg_pose(self):
        """Where the constraint holds the peg: GRASP_OFFSET below the grasp point."""
        ee, orn = self.ee_pos(), self.ee_orn()
        rot = np.asarray(self.p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return ee + rot @ np.array([0.0, 0.0, GRASP_OFFSET]), orn

    def _place_hand(self, pos, opening, roll) -> None:
        super()._place_hand(pos, opening, roll)
        if getattr(self, "peg", None) is not None:  # carry the peg along with the teleport
            pos, orn = self._peg_pose()
            self.p.resetBasePositionAndOrientation(self.peg, pos, orn)
            self.p.resetBaseVelocity(self.peg, (0, 0, 0), (0, 0, 0))

    def _reset_task(self, rng: np.random.Generator) -> None:
        cfg, p = self.cfg, self.p
        if cfg.randomize:
            hole = rng.uniform(cfg.hole_low, cfg.hole_high)
            self._start = rng.uniform(cfg.start_low, cfg.start_high)
            peg_rgb = np.array([rng.uniform(), rng.uniform(), float(rng.integers(0, 2))])
            hole_rgb = np.array([rng.uniform(), rng.uniform(), float(rng.integers(0, 2))])
        else:
            hole = (np.asarray(cfg.hole_low) + np.asarray(cfg.hole_high)) / 2
            self._start = (np.asarray(cfg.start_low) + np.asarray(cfg.start_high)) / 2
            peg_rgb, hole_rgb = np.array([0.2, 0.4, 0.8]), np.array([0.8, 0.3, 0.2])
        p.resetBasePositionAndOrientation(self.hole, (hole[0], hole[1], 0.0), (0, 0, 0, 1))
        p.changeVisualShape(self.peg, -1, rgbaColor=(*peg_rgb, 1.0))
        p.changeVisualShape(self.hole, -1, rgbaColor=(*hole_rgb, 1.0))
        self.peg_rgb, self.hole_rgb = peg_rgb, hole_rgb
        self.gripper_target = PEG_HALF[0]
        self._expert_backing = False

    def _initial_hand_pos(self, rng: np.random.Generator) -> np.ndarray:
        return np.asarray(self._start, np.float64)

    def _apply_action(self, action: np.ndarray) -> None:
        self.move_hand(action[:3])
        self.gripper_target = PEG_HALF[0]

    # ------------------------------------------------------------------ state
    def hole_pos(self) -> np.ndarray:
        """Centre of the hole's mouth (xy of the hole, z of the block top)."""
        pos = np.asarray(self.p.getBasePositionAndOrientation(self.hole)[0])
        return np.array([pos[0], pos[1], pos[2] + HOLE_TOP])

    def peg_bottom(self) -> np.ndarray:
        """Centre of the peg's bottom face, world frame."""
        pos, orn = self.p.getBasePositionAndOrientation(self.peg)
        rot = np.asarray(self.p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        # the peg hangs from a hand pointing down: its local +z points down
        return np.asarray(pos) + rot @ np.array([0.0, 0.0, PEG_HALF[2]])

    def set_peg_pose(self, bottom) -> None:
        """Put the hand so that the peg's bottom centre is at `bottom` (tests)."""
        bottom = np.asarray(bottom, np.float64)
        self._place_hand(bottom + np.array([0.0, 0.0, PEG_HALF[2] + GRASP_OFFSET]),
                         PEG_HALF[0], 0.0)

    def _touching(self) -> set[int]:
        """Bodies the hand or the held peg touch (the peg itself does not count)."""
        hand = super()._touching() - {self.peg}
        return hand | {c[2] for c in self._contacts(bodyA=self.peg) if c[2] != self.robot}

    def in_hand_contact(self, body: int | None = None) -> bool:
        """Touch through the held peg counts as hand contact; the peg itself does not."""
        p = self.p
        if body is None:
            hand = [c for c in p.getContactPoints(bodyA=self.robot)
                    if c[3] in HAND_LINKS and c[2] not in (self.robot, self.peg)]
            peg = [c for c in p.getContactPoints(bodyA=self.peg) if c[2] != self.robot]
        elif body == self.peg:
            return False
        else:
            hand = self.hand_contact_points(body)
            peg = p.getContactPoints(bodyA=self.peg, bodyB=body)
        return len(hand) + len(peg) > 0

    def _task_info(self) -> dict[str, Any]:
        cfg = self.cfg
        hole, bottom = self.hole_pos(), self.peg_bottom()
        xy_error = float(np.linalg.norm(bottom[:2] - hole[:2]))
        depth = float(hole[2] - bottom[2])  # > 0 once the bottom is inside the hole
        return {
            "success": depth > cfg.insert_depth and xy_error < cfg.success_tolerance,
            "xy_error": xy_error,
            "depth": depth,
            "peg_bottom": bottom,
            "peg_top": float(bottom[2] + 2 * PEG_HALF[2]),
            "hole_pos": hole,
            "object_contact": self.contact_during_action(self.hole),
        }

    def _reward(self, info: dict[str, Any]) -> float:
        cfg = self.cfg
        if info["success"]:
            return 0.0  # the base adds the +25
        if info["xy_error"] < cfg.align_tolerance:
            return cfg.z_max - (info["peg_top"] - REF_Z)
        return 5.0 * (cfg.align_tolerance - info["xy_error"])

    # ------------------------------------------------------------------ expert
    def expert_action(self) -> np.ndarray:
        """Line the peg up just above the hole's mouth, then go straight down, correcting xy.

        If the peg comes down off target (xy error over 4 mm below the hover height) it
        backs up to the hover height and lines up again.
        """
        cfg = self.cfg
        hole, bottom = self.hole_pos(), self.peg_bottom()
        err = hole[:2] - bottom[:2]
        xy_error = float(np.linalg.norm(err))
        hover = hole[2] + 0.015  # bottom just above the mouth
        # off target below the hover height: sitting on the block, or about to
        if xy_error > 0.004 and bottom[2] < hover - 0.005:
            self._expert_backing = True
        if self._expert_backing and bottom[2] > hover - 0.002:
            self._expert_backing = False
        if self._expert_backing:
            move, speed = np.array([0.0, 0.0, hover + 0.01 - bottom[2]]), 0.5
        elif xy_error < 0.0015 or bottom[2] < hover - 0.005:
            # aligned (or already in): descend slowly (fast joint motion bends the path),
            # holding xy with a stiff correction
            dz = (hole[2] - cfg.insert_depth - 0.02) - bottom[2]
            move, speed = np.array([3.0 * err[0], 3.0 * err[1], dz]), 0.3
        else:
            move = np.array([err[0], err[1], hover - bottom[2]])
            speed = 1.0 if xy_error > 0.02 else 0.4
        return np.clip(move / cfg.action_scale, -speed, speed).astype(np.float32)
