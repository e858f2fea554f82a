"""Reach: touch a randomly placed block with the hand (a quick sanity task).

Actions (3): dx, dy, dz of the hand, fingers half closed. The block (static, 8 cm blue cube)
is placed uniformly in the reachable part of the table each episode. The block is large and
blue on the brown table, the hand box low and the camera higher than the other tasks', so
that the block covers ~1% of the 84x84 image and the hand never leaves the frame: with the
shared defaults (5 cm red cube, ~50 pixels) the latent model decoded the arm but never the
block (docs/RESULTS.md "Learning evidence").
Reward: -(distance from the grasp point to the block's top centre) each step, +25 when the
hand or fingers touch the block, which is success and ends the episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vtt.envs.base import HOME_JOINTS, EnvConfig, PandaEnv


@dataclass
class ReachConfig(EnvConfig):
    block_half: float = 0.04  # half edge of the cube, m
    block_rgba: tuple[float, float, float, float] = (0.1, 0.25, 0.9, 1.0)
    block_low: tuple[float, float] = (0.40, -0.20)  # xy box the block is placed in, m
    block_high: tuple[float, float] = (0.65, 0.20)
    max_episode_steps: int = 50  # the expert needs ~5 steps; 200 let a random walk succeed
    action_scale: float = 0.03  # reach keeps its own scale and hand orientation
    hand_yaw: float = 0.0  # fingers open along y
    workspace_low: tuple[float, float, float] = (0.35, -0.25, 0.005)
    workspace_high: tuple[float, float, float] = (0.72, 0.25, 0.22)
    camera_eye: tuple[float, float, float] = (1.0, 0.0, 0.8)
    camera_target: tuple[float, float, float] = (0.5, 0.0, 0.1)


class ReachEnv(PandaEnv):
    task = "reach"
    action_dim = 3
    config_cls = ReachConfig
    rest_joints = HOME_JOINTS  # reach keeps its own arm pose

    def _build_scene(self) -> None:
        h = self.cfg.block_half
        self.block = self.spawn_box((h, h, h), mass=0.0, rgba=self.cfg.block_rgba,
                                    pos=(0.55, 0.0, h))

    def _reset_task(self, rng: np.random.Generator) -> None:
        cfg = self.cfg
        if cfg.randomize:
            xy = rng.uniform(cfg.block_low, cfg.block_high)
            yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        else:
            xy, yaw = np.array([0.55, 0.0]), 0.0
        orn = self.p.getQuaternionFromEuler((0, 0, yaw))
        self.p.resetBasePositionAndOrientation(self.block, (xy[0], xy[1], cfg.block_half), orn)
        self.gripper_target = 0.02

    def _goal(self) -> np.ndarray:
        pos = np.asarray(self.p.getBasePositionAndOrientation(self.block)[0])
        return pos + np.array([0.0, 0.0, self.cfg.block_half])

    def _task_info(self) -> dict[str, Any]:
        goal = self._goal()
        return {
            "success": self.in_hand_contact(self.block),
            "block_pos": goal - np.array([0.0, 0.0, self.cfg.block_half]),
            "distance": float(np.linalg.norm(self.ee_pos() - goal)),
        }

    def _reward(self, info: dict[str, Any]) -> float:
        return -info["distance"]

    def expert_action(self) -> np.ndarray:
        delta = self._goal() - self.ee_pos() - np.array([0.0, 0.0, 0.01])
        return np.clip(delta / self.cfg.action_scale, -1.0, 1.0).astype(np.float32)
