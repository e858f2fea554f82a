"""Safety rules of the real-robot bridge, as pure functions of numbers (no I/O, no clock).

`RobotEnv` applies them on every command, in this order:

1. per-step motion limit: the target is at most `max_step_m` (Euclidean) from the measured
   end-effector position (`limit_step`);
2. workspace box: the target is clipped into [workspace_low, workspace_high] (`clip_to_box`);
3. force limit: a bias-removed wrench whose force norm exceeds `force_limit_n` (or torque norm
   `torque_limit_nm`) ends the episode and commands a hold (`wrench_violation`);
4. stale-sensor watchdog: a required topic not heard for `stale_timeout_s` stops the robot
   (hold) and raises `StaleTopicError` (`stale_topics`);
5. start check: no command is ever sent before every required topic has been heard; after
   `start_timeout_s` without one, `MissingTopicError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class RobotSafetyError(RuntimeError):
    """The robot was stopped (or never started) by a safety rule."""


class MissingTopicError(RobotSafetyError):
    """A required sensor topic was never heard within the start timeout; nothing was sent."""


class StaleTopicError(RobotSafetyError):
    """A required sensor topic went silent; a hold was commanded."""


@dataclass
class SafetyConfig:
    workspace_low: list[float] = field(default_factory=lambda: [0.30, -0.25, 0.01])  # m, base frame
    workspace_high: list[float] = field(default_factory=lambda: [0.75, 0.25, 0.40])
    max_step_m: float = 0.03  # largest target displacement from the measured EE per step
    force_limit_n: float = 40.0  # force norm that ends the episode (bias removed)
    torque_limit_nm: float = 8.0  # torque norm that ends the episode
    stale_timeout_s: float = 0.5  # a required topic older than this stops the robot
    start_timeout_s: float = 5.0  # how long to wait for every required topic at start

    def __post_init__(self) -> None:
        low, high = np.asarray(self.workspace_low, float), np.asarray(self.workspace_high, float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(low < high):
            raise ValueError(
                f"workspace_low/high must be 3 numbers each with low < high, got {low}, {high}")
        for name in ("max_step_m", "force_limit_n", "torque_limit_nm", "stale_timeout_s",
                     "start_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"safety.{name} must be > 0, got {getattr(self, name)!r}")


def limit_step(current: np.ndarray, target: np.ndarray, max_step: float) -> tuple[np.ndarray, bool]:
    """Move `target` toward `current` so that |target - current| <= max_step; (target, limited)."""
    current, target = np.asarray(current, float), np.asarray(target, float)
    delta = target - current
    norm = float(np.linalg.norm(delta))
    if norm <= max_step:
        return target, False
    return current + delta * (max_step / norm), True


def clip_to_box(target: np.ndarray, low, high) -> tuple[np.ndarray, bool]:
    """Clip `target` into the box [low, high]; (clipped target, whether it changed)."""
    target = np.asarray(target, float)
    clipped = np.clip(target, np.asarray(low, float), np.asarray(high, float))
    return clipped, bool(np.any(clipped != target))


def safe_target(current, target, cfg: SafetyConfig) -> tuple[np.ndarray, dict]:
    """Apply the per-step limit then the workspace box; returns the target and what fired."""
    limited_target, limited = limit_step(current, target, cfg.max_step_m)
    boxed, clipped = clip_to_box(limited_target, cfg.workspace_low, cfg.workspace_high)
    return boxed, {"step_limited": limited, "workspace_clipped": clipped}


def wrench_violation(wrench: np.ndarray, cfg: SafetyConfig) -> str | None:
    """A description of the force/torque limit the wrench breaks, or None."""
    w = np.asarray(wrench, float)
    force, torque = float(np.linalg.norm(w[:3])), float(np.linalg.norm(w[3:6]))
    if force > cfg.force_limit_n:
        return f"force {force:.1f} N > force_limit_n {cfg.force_limit_n} N"
    if torque > cfg.torque_limit_nm:
        return f"torque {torque:.2f} Nm > torque_limit_nm {cfg.torque_limit_nm} Nm"
    return None


def stale_topics(last_heard: dict[str, float | None], now: float, timeout: float) -> list[str]:
    """Topics never heard (None) or last heard more than `timeout` seconds before `now`."""
    return [t for t, when in last_heard.items() if when is None or now - when > timeout]
