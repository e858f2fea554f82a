"""The replay service's configuration: what it stores, its bounds, its pacing and its threads."""

from __future__ import annotations

from dataclasses import dataclass, field

from proto import keys
from proto.limits import DEFAULT_LIMITS, Limits
from proto.messages import MAX_RETRY_AFTER_S

MiB = 1 << 20


@dataclass
class ReplayConfig:
    run: str = "default"
    replay_id: str = "replay"
    capacity_steps: int = 100_000  # memory bound: FIFO eviction of whole oldest episodes
    # What the store holds comes from here, never from the first chunk to arrive: the task
    # (its action size from vtt.envs.ACTION_DIMS; chunks of another task are refused) or an
    # explicit action_dim (any task; both: they must agree). One of the two is required.
    task: str | None = None
    action_dim: int | None = None
    seq_len: int = 8  # S: windows of S+1 frames
    data_dir: str | None = None  # persistence (segment log) when set
    segment_bytes: int = 64 * MiB
    max_disk_bytes: int | None = None  # default: twice the bytes of capacity_steps steps
    fsync: bool = True  # ack only after fsync (when persisting)
    min_size: int = 1  # steps inserted before any sample is served
    samples_per_insert: float = 0.0  # windows sampled per step inserted; 0 = no ratio limit
    error_buffer: float | None = None  # default: large enough that neither side deadlocks
    insert_wait_s: float = 0.25  # one bounded wait slice while inserts are rate limited
    # while inserts are rate limited, the chunks waiting are acked "held" with this
    # retry_after (seconds the actor waits before resending without further word), renewed
    # every held_retry_s / 3
    held_retry_s: float = 10.0
    ingest_queue: int = 1024  # chunks received, not yet processed ...
    ingest_queue_bytes: int = 256 * MiB  # ... and their bytes (at least the chunk byte limit)
    ingest_put_wait_s: float = 1.0  # a full queue holds the Zenoh callback this long, then
    # the chunk is dropped unacked and counted "busy" (the actor resends it)
    ingest_group: int = 64  # chunks processed per fsync
    sample_queue: int = 32  # sample queries waiting (then "busy")
    sample_threads: int = 2
    # Batches are sent from a shared-memory pool of this size when Zenoh allows it (a
    # receiver on the same host then maps them instead of reading them off a socket;
    # elsewhere Zenoh sends the bytes as usual). 0 (the default) turns it off: the pool's
    # provider starts Zenoh's SCHED_FIFO watchdog threads, which starved loaded processes
    # (services/transport.py, `ZenohConfig.shared_memory`, off by default too; with the
    # transport's shared memory off a pool only adds a copy). Turn both on together.
    shm_pool_bytes: int = 0
    seed: int = 0
    # a demonstration set (`vtt demos record`) loaded into a table of its own: every model
    # and SAC batch draws demo_ratio of its windows from it (services/replay/demo_store.py)
    demos: str | None = None
    demo_ratio: float = 0.5
    limits: Limits = field(default_factory=lambda: DEFAULT_LIMITS)

    def __post_init__(self) -> None:
        keys.check_id(self.run, "run")
        keys.check_id(self.replay_id, "replay_id")
        for name in (
            "capacity_steps",
            "seq_len",
            "min_size",
            "ingest_queue",
            "ingest_group",
            "sample_queue",
            "sample_threads",
            "segment_bytes",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ReplayConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.task is not None:
            from vtt.envs import ACTION_DIMS  # a dict: importing vtt.envs loads no env

            keys.check_id(self.task, "task")
            if self.task not in ACTION_DIMS:
                raise ValueError(
                    f"ReplayConfig.task {self.task!r} is not a known task ({sorted(ACTION_DIMS)});"
                    " give action_dim instead"
                )
            if self.action_dim is not None and int(self.action_dim) != ACTION_DIMS[self.task]:
                raise ValueError(
                    f"ReplayConfig.action_dim {self.action_dim} differs from task "
                    f"{self.task!r}'s {ACTION_DIMS[self.task]}"
                )
            self.action_dim = ACTION_DIMS[self.task]
        if self.action_dim is None:
            raise ValueError(
                "ReplayConfig needs the task or the action_dim of what it stores "
                "(it never takes them from the first chunk to arrive)"
            )
        if not 1 <= int(self.action_dim) <= self.limits.max_action_dim:
            raise ValueError(
                f"ReplayConfig.action_dim must be in 1..{self.limits.max_action_dim}, "
                f"got {self.action_dim}"
            )
        self.action_dim = int(self.action_dim)
        if not 0 < float(self.held_retry_s) <= MAX_RETRY_AFTER_S:
            raise ValueError(
                f"ReplayConfig.held_retry_s must be in (0, {MAX_RETRY_AFTER_S}], "
                f"got {self.held_retry_s}"
            )
        if int(self.ingest_queue_bytes) < self.limits.max_chunk_bytes:
            raise ValueError(
                f"ReplayConfig.ingest_queue_bytes ({self.ingest_queue_bytes}) must be at least "
                f"the chunk byte limit ({self.limits.max_chunk_bytes})"
            )
        if not 0.0 <= float(self.demo_ratio) < 1.0:
            raise ValueError(f"ReplayConfig.demo_ratio must be in [0, 1), got {self.demo_ratio}")
        if int(self.shm_pool_bytes) < 0:
            raise ValueError(
                f"ReplayConfig.shm_pool_bytes must be >= 0 (0: off), got {self.shm_pool_bytes}"
            )
