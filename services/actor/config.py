"""The actor service's configuration (`ActorConfig`): its envs, seeds, chunks, outbox and
weights polling; no torch or Zenoh loads with it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from proto import keys
from proto.limits import DEFAULT_LIMITS, Limits
from services.builder import CHUNK_STEPS


@dataclass
class ActorConfig:
    run: str = "default"
    actor_id: str = "actor-0"
    task: str = "reach"
    num_envs: int = 1  # E envs stepped in this process, inference batched across them
    seed: int = 0  # env i is seeded with seed * 1000 + i; the exploration noise with seed
    # 0 for a fresh run; a resumed run passes its env steps so far, so that its envs and its
    # exploration noise draw new random streams instead of replaying the first segment's scenes
    seed_stream: int = 0
    chunk_steps: int = CHUNK_STEPS  # K steps per StepChunk
    outbox_capacity: int = 64  # unacknowledged chunks held before stepping pauses
    resend_after_s: float = 3.0  # resend a chunk not acknowledged within this time
    ack_silence_s: float = 30.0  # warn when chunks wait this long with no ack from a replay
    random_steps: int = 0  # uniform random actions for this many steps, even with weights
    explore: bool = True  # sample from the policy (training); False: its mean
    weights_timeout_s: float = 5.0  # one get on `weights`
    weights_poll_s: float = 30.0  # fetch the latest weights at least this often
    env: str = "sim"  # "sim" or "robot"
    robot_config: str | None = None  # JSON file for env="robot"
    env_overrides: dict[str, Any] = field(default_factory=dict)
    # each sim env in a worker process (`vtt.envs.worker`): PyBullet holds the GIL, so an env
    # stepped in this process stalls the other threads (the learner's, in local mode)
    env_workers: bool = True
    # key file: load only weights whose tag verifies (proto/signing.py); None: any weights
    weights_key: str | None = None
    # a robot actor refuses a transport on which anyone may send it weights (no key, no
    # TLS) unless this is set
    insecure: bool = False
    limits: Limits = field(default_factory=lambda: DEFAULT_LIMITS)
    # the vision-touch guard (vtt/guard.py): "off", a `vtt guard calibrate` file (armed), or
    # None: the robot config's `guard` section for env="robot", not armed for sim envs
    guard: str | None = None

    def __post_init__(self) -> None:
        keys.check_id(self.run, "run")
        keys.check_id(self.actor_id, "actor_id")
        keys.check_id(self.task, "task")
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        if self.seed_stream < 0:
            raise ValueError(f"seed_stream must be >= 0, got {self.seed_stream}")
        if not 1 <= self.chunk_steps <= self.limits.max_chunk_steps:
            raise ValueError(
                f"chunk_steps must be in 1..{self.limits.max_chunk_steps}, got {self.chunk_steps}"
            )
        if self.env not in ("sim", "robot"):
            raise ValueError(f"env must be 'sim' or 'robot', got {self.env!r}")
        if self.env == "robot" and not self.robot_config:
            raise ValueError("env='robot' needs robot_config (a JSON file)")
