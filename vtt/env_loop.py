"""E envs stepped together, one action each per step, with each episode's running figures:
the one env loop of the actors, the evaluation, `vtt viz reconstruction` and
`vtt bench representation`.

    loop = EnvLoop(envs, max_steps=None)
    loop.reset(slot, seed=s)             # starts an episode in that slot (obs in loop.obs)
    for t in loop.step(actions):         # actions[slot] for every slot; idle slots' unused
        ...                              # t.slot, t.action, t.reward, t.obs, t.ended, ...
        if t.ended:
            loop.reset(t.slot) or loop.idle(t.slot)

The loop owns the stepping (`vtt.envs.worker.step_all`: envs in worker processes step in
parallel), the latest observation of every slot, and each episode's return, length and
success (`info["success"]` at any step). An episode ends when the env terminates or
truncates it, or after `max_steps` steps. What acts, what the transitions feed (the actor's
chunker, an evaluation's tallies, a recording) and which episode a slot starts next stay
with the caller, as in Acme's environment loop with its actor and observers.

An idle slot keeps its last observation (a batched policy may still be handed it) and is
not stepped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from vtt.envs.worker import step_all


@dataclass
class Transition:
    """What one slot's env did in one step, and its episode's figures so far."""

    slot: int
    action: Any
    reward: float
    terminated: bool
    truncated: bool
    obs: dict
    info: dict
    ended: bool  # the episode is over (terminated, truncated, or max_steps reached)
    episode_return: float
    episode_steps: int
    success: bool  # info["success"] at any step of the episode so far


class EnvLoop:
    def __init__(self, envs: list, max_steps: int | None = None):
        if not envs:
            raise ValueError("an EnvLoop needs at least one env")
        self.envs = list(envs)
        self.max_steps = max_steps
        n = len(self.envs)
        self.obs: list = [None] * n
        self.active = [False] * n
        self.episode_return = [0.0] * n
        self.episode_steps = [0] * n
        self.success = [False] * n
        self.steps = 0  # env steps taken over all slots

    def __len__(self) -> int:
        return len(self.envs)

    def reset(self, slot: int, **reset_kwargs) -> tuple[dict, dict]:
        """Start an episode in `slot` (`env.reset(**reset_kwargs)`); its (obs, info)."""
        obs, info = self.envs[slot].reset(**reset_kwargs)
        self.obs[slot] = obs
        self.active[slot] = True
        self.episode_return[slot], self.episode_steps[slot] = 0.0, 0
        self.success[slot] = False
        return obs, info

    def idle(self, slot: int) -> None:
        """Step `slot` no more until it is reset; it keeps its last observation."""
        self.active[slot] = False

    def step(self, actions) -> list[Transition]:
        """Step every active slot with `actions[slot]`, in slot order."""
        slots = [i for i, on in enumerate(self.active) if on]
        results = step_all([self.envs[i] for i in slots], [actions[i] for i in slots])
        out = []
        for i, (obs, reward, terminated, truncated, info) in zip(slots, results, strict=True):
            self.obs[i] = obs
            self.episode_return[i] += float(reward)
            self.episode_steps[i] += 1
            self.success[i] = self.success[i] or bool(info.get("success", False))
            self.steps += 1
            ended = bool(terminated or truncated) or (
                self.max_steps is not None and self.episode_steps[i] >= self.max_steps)
            out.append(Transition(i, actions[i], reward, bool(terminated), bool(truncated), obs,
                                  info, ended, self.episode_return[i], self.episode_steps[i],
                                  self.success[i]))
        return out

    def close(self) -> None:
        for env in self.envs:
            env.close()
