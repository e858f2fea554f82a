"""The episode chunker: K steps per chunk, the reset observation in the first one only."""

from __future__ import annotations

import numpy as np
import pytest

from vtt.acting import EpisodeChunker


def _obs(i):
    return {"rgb": np.full((3, 84, 84), i % 255, np.uint8), "wrench": np.full(6, i, np.float32)}


def test_chunker_cuts_k_steps_and_carries_reset_obs_once():
    c = EpisodeChunker(3)
    c.reset(5, _obs(0), contact=True)
    chunks = [c.add(np.zeros(3), 1.0, False, i == 6, _obs(i + 1), False) for i in range(7)]
    got = [ch for ch in chunks if ch is not None]
    assert [len(ch["reward"]) for ch in got] == [3, 3, 1]
    assert [ch["first_step"] for ch in got] == [0, 3, 6]
    assert "reset_rgb" in got[0] and "reset_rgb" not in got[1]
    assert got[0]["reset_contact"] == 1.0 and got[2]["truncated"].tolist() == [True]
    assert got[1]["wrench"][0, 0] == 4.0  # o_4 follows a_3
    with pytest.raises(RuntimeError):
        c.add(np.zeros(3), 0.0, False, False, _obs(0), False)  # the episode ended
