"""Whole episodes from StepChunk streams, and back: what a dataset format converts.

    episodes, skipped = assemble(chunks)      # a demo set's or a replay log's chunks, in order
    chunks = cut(episode, chunk_steps=16, episode_id=k, seq0=n, task="reach", run="demos")

An `Episode` of T steps holds T+1 observations (o_0 the reset observation, o_t the one step t
led to), T actions a_0..a_{T-1}, T rewards r_1..r_T, and how its last step ended (terminated,
truncated; both false for an episode whose end is not in the log). `assemble` follows the
replay's own rules (`vtt/replay/table.py`): an episode starts at the chunk with first_step 0
and continues chunk by chunk; a chunk already covered is a duplicate and is skipped; an
episode whose first chunk is gone (a replay log whose oldest segments were deleted) or whose
chunks leave a gap is skipped, and counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from proto.messages import StepChunk
from vtt.acting.chunker import EpisodeChunker


@dataclass
class Episode:
    task: str
    rgb: np.ndarray  # uint8 (T+1, 3, H, W): o_0 .. o_T
    wrench: np.ndarray  # float32 (T+1, 6)
    contact: np.ndarray  # bool (T+1,)
    action: np.ndarray  # float32 (T, A): a_t, taken at o_t
    reward: np.ndarray  # float32 (T,): r_{t+1}, after a_t
    terminated: bool  # how step T ended
    truncated: bool
    source: dict = field(default_factory=dict)  # where it came from (actor_id, episode_id)
    success: bool | None = None  # None: not recorded (a replay's chunks do not say)

    @property
    def steps(self) -> int:
        return int(self.action.shape[0])

    @property
    def ended(self) -> bool:
        return self.terminated or self.truncated


class _Open:
    def __init__(self, chunk: StepChunk):
        self.first = chunk
        self.chunks = [chunk]
        self.length = chunk.num_steps
        self.broken = False


def assemble(chunks) -> tuple[list[Episode], int]:
    """The whole episodes in `chunks` (ordered by their first chunk), and how many episodes
    were skipped (no first chunk, or a gap)."""
    open_eps: dict[tuple[str, int], _Open] = {}
    orphans: set[tuple[str, int]] = set()
    for chunk in chunks:
        key = (chunk.actor_id, chunk.episode_id)
        ep = open_eps.get(key)
        if ep is None:
            if chunk.first_step != 0:
                orphans.add(key)
                continue
            open_eps[key] = _Open(chunk)
            continue
        if ep.broken or chunk.first_step + chunk.num_steps <= ep.length:
            continue  # a duplicate, or a broken episode's later chunk
        if chunk.first_step != ep.length or ep.chunks[-1].ends_episode:
            ep.broken = True
            continue
        ep.chunks.append(chunk)
        ep.length += chunk.num_steps
    episodes = [_episode(ep) for ep in open_eps.values() if not ep.broken]
    return episodes, len(orphans) + sum(ep.broken for ep in open_eps.values())


def _episode(ep: _Open) -> Episode:
    cs, first, last = ep.chunks, ep.first, ep.chunks[-1]
    return Episode(
        task=first.task,
        rgb=np.concatenate([first.rgb0[None], *[c.rgb for c in cs]]),
        wrench=np.concatenate([first.wrench0[None], *[c.wrench for c in cs]]),
        contact=np.concatenate([[bool(first.contact0)], *[c.contact for c in cs]]).astype(bool),
        action=np.concatenate([c.action for c in cs]),
        reward=np.concatenate([c.reward for c in cs]),
        terminated=bool(last.terminated[-1]), truncated=bool(last.truncated[-1]),
        source={"actor_id": first.actor_id, "episode_id": int(first.episode_id)},
    )


def cut(ep: Episode, chunk_steps: int, episode_id: int, seq0: int, task: str,
        run: str, actor_id: str = "demo") -> list[StepChunk]:
    """`ep` as the StepChunks an actor would have published: through the actors' own
    chunker (chunks of `chunk_steps` steps, chunk_seq from `seq0`, the first with the reset
    observation, policy version 0)."""
    chunker = EpisodeChunker(chunk_steps)
    chunker.reset(episode_id, {"rgb": ep.rgb[0], "wrench": ep.wrench[0]}, bool(ep.contact[0]))
    chunks = []
    for t in range(ep.steps):
        last = t == ep.steps - 1
        chunk = chunker.add(ep.action[t], ep.reward[t], last and ep.terminated,
                            last and ep.truncated, {"rgb": ep.rgb[t + 1],
                                                    "wrench": ep.wrench[t + 1]},
                            bool(ep.contact[t + 1]))
        if chunk is not None:
            chunks.append(chunk)
    rest = chunker.flush()  # an episode whose end is not in the data
    if rest is not None:
        chunks.append(rest)
    return [chunk_message(c, seq0 + n, task, run, actor_id) for n, c in enumerate(chunks)]


def chunk_message(chunk: dict, seq: int, task: str, run: str, actor_id: str) -> StepChunk:
    """The StepChunk of one `EpisodeChunker` chunk (the fields an actor publishes)."""
    first = chunk["first_step"] == 0
    return StepChunk(
        run=run, actor_id=actor_id, episode_id=int(chunk["episode_id"]), chunk_seq=seq,
        first_step=int(chunk["first_step"]), policy_version=0, task=task,
        rgb=chunk["rgb"], wrench=chunk["wrench"], contact=chunk["contact"].astype(bool),
        action=chunk["action"], reward=chunk["reward"], terminated=chunk["terminated"],
        truncated=chunk["truncated"],
        rgb0=chunk["reset_rgb"] if first else None,
        wrench0=chunk["reset_wrench"] if first else None,
        contact0=bool(chunk["reset_contact"]) if first else None,
    )
