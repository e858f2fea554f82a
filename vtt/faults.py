"""Injected sensor faults: what a broken camera or F/T sensor would hand the policy.

A sim env made with `fault=NAME` (`--env-set fault=frozen`, or the fake robot's `--fault`)
passes every observation through a `SensorFaults`, which leaves steps before `fault_start`
alone and from then on, for the rest of the episode:

| fault | what the policy gets | `fault_level` (default) |
| --- | --- | --- |
| frozen | the image of step `fault_start - 1`, repeated | - |
| swapped | the image of the same step of the previous episode (the reset image of this one in an env's first episode) | - |
| occluded | a square patch of the image blanked (black), centred | side as a fraction of the image (0.5) |
| drift | the wrench plus a bias growing by `level` N per step on every force axis | N per step (0.5) |
| dropout | a wrench of zeros | - |
| delayed | the wrench of `level` steps earlier | steps (5) |
| camera_offset | the image from a camera moved by `level` metres (eye and target, along +y) | metres (0.05) |

The contact label and every other info field stay the simulator's truth. `camera_offset`
moves the view matrix, so the env applies it (`camera_shift`); the rest act on arrays here.
"""

from __future__ import annotations

from collections import deque

import numpy as np

FAULTS = ("frozen", "swapped", "occluded", "drift", "dropout", "delayed", "camera_offset")
DEFAULT_LEVELS = {"occluded": 0.5, "drift": 0.5, "delayed": 5.0, "camera_offset": 0.05}


def check_fault(fault: str | None, start: int, level: float | None) -> None:
    """ValueError (one line) on an unknown fault, a negative start or a bad level."""
    if fault is None:
        return
    if fault not in FAULTS:
        raise ValueError(f"unknown fault {fault!r}; known: {', '.join(FAULTS)}")
    if start < 0:
        raise ValueError(f"fault_start must be >= 0, got {start}")
    if level is not None and not (np.isfinite(level) and level > 0):
        raise ValueError(f"fault_level must be a positive number, got {level}")
    if fault == "occluded" and level is not None and level > 1:
        raise ValueError(f"fault_level of occluded is a fraction of the image in (0, 1], got {level}")


class SensorFaults:
    """One env's fault state; `reset` at every episode start, `apply` on every observation
    (step 0 is the reset observation)."""

    def __init__(self, fault: str | None, start: int = 20, level: float | None = None):
        check_fault(fault, start, level)
        self.fault = fault
        self.start = int(start)
        self.level = float(DEFAULT_LEVELS.get(fault, 0.0) if level is None else level)
        self._frozen: np.ndarray | None = None
        self._this_episode: list[np.ndarray] = []
        self._previous: list[np.ndarray] = []
        self._wrenches: deque = deque(maxlen=max(1, int(round(self.level))) + 1)

    def reset(self) -> None:
        if self._this_episode:
            self._previous = self._this_episode
        self._this_episode = []
        self._frozen = None
        self._wrenches.clear()

    def active(self, step: int) -> bool:
        return self.fault is not None and step >= self.start

    def camera_shift(self, step: int) -> float:
        """Metres the camera is moved at `step` (0 unless camera_offset is active)."""
        return self.level if self.fault == "camera_offset" and self.active(step) else 0.0

    def apply(self, obs: dict, step: int) -> dict:
        """The observation the policy gets at `step` (a new dict; the input is not changed)."""
        if self.fault is None:
            return obs
        rgb, wrench = obs["rgb"], obs["wrench"]
        if self.fault == "swapped":
            self._this_episode.append(rgb)
        self._wrenches.append(np.asarray(wrench, np.float32).copy())
        if not self.active(step):
            if self.fault == "frozen":
                self._frozen = rgb
            return obs
        f = self.fault
        if f == "frozen":
            if self._frozen is None:  # fault_start 0: the reset image is the frozen one
                self._frozen = rgb
            rgb = self._frozen
        elif f == "swapped":
            donor = self._previous or self._this_episode
            rgb = donor[min(step, len(donor) - 1)] if self._previous else donor[0]
        elif f == "occluded":
            rgb = rgb.copy()
            h, w = rgb.shape[-2:]
            side = max(1, int(round(self.level * min(h, w))))
            y0, x0 = (h - side) // 2, (w - side) // 2
            rgb[..., y0:y0 + side, x0:x0 + side] = 0
        elif f == "drift":
            ramp = self.level * (step - self.start + 1)
            wrench = np.asarray(wrench, np.float32).copy()
            wrench[:3] += np.float32(ramp)
        elif f == "dropout":
            wrench = np.zeros_like(np.asarray(wrench, np.float32))
        elif f == "delayed":
            wrench = self._wrenches[0]
        return {**obs, "rgb": rgb, "wrench": wrench}
