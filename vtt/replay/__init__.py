"""Replay data structures: sequence store, window sampler, rate limiter, segment log.

No networking here: the replay service (services/replay/) wires these to Zenoh and disk.
See docs/REPLAY.md for the invariants each one keeps.
"""

from vtt.replay.limiter import RateLimiter
from vtt.replay.persist import SegmentLog
from vtt.replay.sampler import WindowSampler
from vtt.replay.store import NotEnoughData, SequenceStore, UnknownEpisode

__all__ = [
    "NotEnoughData",
    "RateLimiter",
    "SegmentLog",
    "SequenceStore",
    "UnknownEpisode",
    "WindowSampler",
]
