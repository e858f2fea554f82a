"""The learner service's configuration: the library learner's schedule and this service's
transport (`LearnerConfig`); no torch or Zenoh loads with it."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from proto import keys
from vtt.config import ScheduleConfig


@dataclass
class LearnerConfig(ScheduleConfig):
    """The library learner's schedule (`ScheduleConfig`) and this service's transport."""

    run: str = "default"
    replay_id: str = "replay"
    prefetch_depth: int = 2  # sample requests in flight per batch kind
    sample_timeout_s: float = 2.0  # the replay may hold a request this long (rate limiter)
    transfer_slack_s: float = 5.0  # on top of that, for the batch's transfer
    status_every_s: float = 1.0  # how often the replay's step count is read
    replay_silence_s: float = 30.0  # warn when the replay has not answered for this long
    weights_key: str | None = None  # key file: sign the weights (proto/signing.py)

    def __post_init__(self) -> None:
        super().__post_init__()
        keys.check_id(self.run, "run")
        if int(self.prefetch_depth) < 1:
            raise ValueError(f"LearnerConfig.prefetch_depth must be >= 1, got "
                             f"{self.prefetch_depth}")

    def schedule(self) -> ScheduleConfig:
        """The library learner's part of this config (everything but the transport)."""
        names = {f.name for f in fields(ScheduleConfig)}
        return ScheduleConfig(**{k: v for k, v in asdict(self).items() if k in names})
