"""The observation and batch contract every part of the library shares.

An observation is `{"rgb": uint8 IMAGE_SHAPE, "wrench": float32 (WRENCH_DIM,)}` (force in N,
torque in Nm, at the wrist). A batch of B windows of S steps holds S+1 frames each:

    rgb     uint8   (B, S+1, 3, 84, 84)     frames o_t .. o_{t+S}
    wrench  float32 (B, S+1, 6)
    contact float32 (B, S+1)                 1 where the hand touches something
    action  float32 (B, S, A)                a_t .. a_{t+S-1}
    reward  float32 (B, S)
    done    float32 (B, S)

and may say, under DEMO_WINDOWS (an int), that its last this-many windows are demonstrations
(`--demos`); absent, none are.

The wire contract (`proto/`, which imports no library code) keeps its own copy of these
names and sizes in `proto.messages.BATCH_KEYS` (and DEMO_WINDOWS) and `proto.limits.Limits`; a test holds the
two equal.
"""

from __future__ import annotations

import numpy as np

IMAGE_SHAPE = (3, 84, 84)  # (C, H, W) of every rgb frame
WRENCH_DIM = 6  # force xyz, torque xyz
OBS_KEYS = ("rgb", "wrench")
BATCH_KEYS = ("rgb", "wrench", "contact", "action", "reward", "done")
DEMO_WINDOWS = "demo_windows"


def batch_shapes(batch_size: int, seq_len: int, action_dim: int,
                 image_shape: tuple[int, ...] = IMAGE_SHAPE
                 ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """(shape, dtype) of each array of a batch of `batch_size` windows of `seq_len` steps."""
    b, s, a = int(batch_size), int(seq_len), int(action_dim)
    f32 = np.dtype(np.float32)
    return {
        "rgb": ((b, s + 1, *image_shape), np.dtype(np.uint8)),
        "wrench": ((b, s + 1, WRENCH_DIM), f32),
        "contact": ((b, s + 1), f32),
        "action": ((b, s, a), f32),
        "reward": ((b, s), f32),
        "done": ((b, s), f32),
    }
