"""Synthetic episodes as StepChunks of real size, for the transport bench and the tests.

Frames are cheap deterministic patterns (not rendered), so a generator costs little CPU
next to what it measures.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from proto.messages import StepChunk


class ChunkMaker:
    """Chunks of consecutive episodes of one actor, with a per-actor chunk_seq."""

    def __init__(
        self,
        run: str,
        actor_id: str,
        action_dim: int = 3,
        chunk_steps: int = 16,
        episode_steps: int = 64,
        task: str = "reach",
        seed: int = 0,
        image_shape: tuple[int, int, int] = (3, 84, 84),
    ):
        if chunk_steps < 1 or episode_steps < 1:
            raise ValueError("chunk_steps and episode_steps must be >= 1")
        self.run, self.actor_id, self.task = run, actor_id, task
        self.action_dim, self.chunk_steps, self.episode_steps = (
            action_dim,
            chunk_steps,
            episode_steps,
        )
        self.image_shape = image_shape
        self.rng = np.random.default_rng(seed)
        self.seq = 0
        self.episode = 0
        self._frames = self.rng.integers(0, 256, size=(64, *image_shape), dtype=np.uint8)

    def episode_chunks(self, episode_id: int | None = None) -> list[StepChunk]:
        """All chunks of one episode of `episode_steps` steps (truncated at its end)."""
        ep = self.episode if episode_id is None else episode_id
        self.episode = ep + 1
        out, t = [], 0
        while t < self.episode_steps:
            k = min(self.chunk_steps, self.episode_steps - t)
            out.append(self.chunk(ep, t, k, last=t + k == self.episode_steps))
            t += k
        return out

    def chunk(self, episode_id: int, first_step: int, k: int, last: bool = False) -> StepChunk:
        idx = (np.arange(first_step, first_step + k) + episode_id * 7) % len(self._frames)
        truncated = np.zeros(k, bool)
        truncated[-1] = last
        c = StepChunk(
            run=self.run,
            actor_id=self.actor_id,
            episode_id=episode_id,
            chunk_seq=self.seq,
            first_step=first_step,
            policy_version=0,
            task=self.task,
            rgb=self._frames[idx],
            wrench=self.rng.standard_normal((k, 6)).astype(np.float32),
            contact=self.rng.random(k) < 0.2,
            action=self.rng.uniform(-1, 1, (k, self.action_dim)).astype(np.float32),
            reward=self.rng.standard_normal(k).astype(np.float32),
            terminated=np.zeros(k, bool),
            truncated=truncated,
        )
        if first_step == 0:
            c.rgb0 = self._frames[(episode_id * 7 - 1) % len(self._frames)]
            c.wrench0 = np.zeros(6, np.float32)
            c.contact0 = False
        self.seq += 1
        return c

    def stream(self) -> Iterator[StepChunk]:
        while True:
            yield from self.episode_chunks()
