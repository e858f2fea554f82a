"""Cut one env's episode stream into StepChunk field dicts of at most K steps.

An episode is a reset observation o_0 then steps t=1..T, each (a_{t-1}, r_t, terminated,
truncated, o_t). `EpisodeChunker` collects them and hands back a chunk (a plain dict of
numpy arrays and scalars, the StepChunk fields without the envelope) when K steps are in or
the episode ends. The first chunk of an episode carries o_0 as `reset_*`.
"""

from __future__ import annotations

import numpy as np


class EpisodeChunker:
    def __init__(self, chunk_steps: int):
        if chunk_steps < 1:
            raise ValueError(f"chunk_steps must be >= 1, got {chunk_steps}")
        self.chunk_steps = chunk_steps
        self.episode_id: int | None = None
        self._reset_obs: dict | None = None
        self._steps: list[tuple] = []
        self._first_step = 0  # index (0-based) within the episode of the chunk's first step
        self._chunk_index = 0  # chunks already emitted for this episode
        self.steps_in_episode = 0

    def reset(self, episode_id: int, obs: dict, contact: bool) -> None:
        """Start episode `episode_id` from reset observation `obs`."""
        if self._steps:
            raise RuntimeError("reset before the previous episode's steps were flushed")
        self.episode_id = episode_id
        self._reset_obs = {
            "reset_rgb": np.ascontiguousarray(obs["rgb"], dtype=np.uint8),
            "reset_wrench": np.asarray(obs["wrench"], dtype=np.float32),
            "reset_contact": float(bool(contact)),
        }
        self._first_step = 0
        self._chunk_index = 0
        self.steps_in_episode = 0

    def add(self, action, reward, terminated, truncated, obs, contact) -> dict | None:
        """Record one step; returns a finished chunk or None."""
        if self.episode_id is None:
            raise RuntimeError("add before reset")
        self._steps.append((np.asarray(action, dtype=np.float32), float(reward),
                            bool(terminated), bool(truncated), obs["rgb"], obs["wrench"],
                            bool(contact)))
        self.steps_in_episode += 1
        if terminated or truncated or len(self._steps) >= self.chunk_steps:
            return self._flush(last=bool(terminated or truncated))
        return None

    def flush(self) -> dict | None:
        """The steps collected so far as a chunk (the episode goes on), or None if none."""
        return self._flush(last=False) if self._steps else None

    def _flush(self, last: bool) -> dict:
        steps = self._steps
        chunk = {
            "episode_id": int(self.episode_id),
            "chunk_index": self._chunk_index,
            "first_step": self._first_step,
            "last": last,
            "action": np.stack([s[0] for s in steps]).astype(np.float32),
            "reward": np.array([s[1] for s in steps], dtype=np.float32),
            "terminated": np.array([s[2] for s in steps], dtype=bool),
            "truncated": np.array([s[3] for s in steps], dtype=bool),
            "rgb": np.stack([np.asarray(s[4], dtype=np.uint8) for s in steps]),
            "wrench": np.stack([np.asarray(s[5], dtype=np.float32) for s in steps]),
            "contact": np.array([s[6] for s in steps], dtype=np.float32),
        }
        if self._chunk_index == 0:
            chunk.update(self._reset_obs)
        self._first_step += len(steps)
        self._chunk_index += 1
        self._steps = []
        if last:
            self.episode_id = None
        return chunk
