"""Configured bounds every decoder enforces (sizes, lengths, dimensions).

A message over any bound is rejected with `ProtocolError("over_limit")` (or "oversized" for
the raw payload) before any array is built. The defaults fit the paper's setting (84x84 RGB,
6-D wrench, action dim <= 7, batch 256 of S+1 = 9 frames, paper-size weights) with room.
"""

from __future__ import annotations

from dataclasses import dataclass

MiB = 1 << 20


@dataclass(frozen=True)
class Limits:
    image_shape: tuple[int, int, int] = (3, 84, 84)  # (C, H, W) of every rgb frame, uint8
    wrench_dim: int = 6  # force (N) xyz, torque (Nm) xyz
    max_chunk_steps: int = 256  # K: steps in one StepChunk
    max_action_dim: int = 16  # A
    max_batch_size: int = 1024  # B: windows in one Batch / SampleRequest
    max_seq_len: int = 64  # S: a window holds S+1 frames
    max_id_len: int = 64  # run, actor_id, role, replay id, task: [A-Za-z0-9_-]{1,64}
    max_text_len: int = 1024  # free text (error detail, status values)
    max_episode_id: int = (1 << 63) - 1
    max_chunk_seq: int = (1 << 63) - 1
    max_first_step: int = 1 << 31  # step index inside one episode
    max_timeout_s: float = 600.0  # SampleRequest.timeout
    max_tensors: int = 4096  # tensors in one Weights message
    max_status_fields: int = 256
    max_chunk_bytes: int = 16 * MiB  # encoded StepChunk payload
    max_batch_bytes: int = 1024 * MiB  # encoded Batch payload (256 x 9 frames ~ 49 MiB)
    max_weights_bytes: int = 1024 * MiB  # encoded Weights payload
    max_small_bytes: int = 64 * 1024  # Ack, SampleRequest, WeightsAnnounce, Heartbeat, Status

    def __post_init__(self) -> None:
        for name in (
            "wrench_dim",
            "max_chunk_steps",
            "max_action_dim",
            "max_batch_size",
            "max_seq_len",
            "max_id_len",
            "max_chunk_bytes",
            "max_batch_bytes",
            "max_weights_bytes",
            "max_small_bytes",
        ):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"Limits.{name} must be positive, got {getattr(self, name)}")
        if len(self.image_shape) != 3 or min(self.image_shape) <= 0:
            raise ValueError(
                f"Limits.image_shape must be 3 positive ints (C,H,W), got {self.image_shape}"
            )


DEFAULT_LIMITS = Limits()
