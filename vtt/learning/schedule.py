"""The SLAC learner's schedule: its budget, phases, publication, checkpoint and evaluation
cadence (`ScheduleConfig`). Kept apart from `vtt.learning.learner` so that a run's configs can
be built without loading torch (`services/run_spec.py`, `vtt up`'s supervisor)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ScheduleConfig:
    task: str = "reach"  # the evaluation env's task (actors choose their own)
    run_dir: str = "runs/default"  # checkpoints/, eval.csv, eval.png, train.csv
    min_env_steps: int = 1000  # initial collection before any update
    pretrain_updates: int = 100  # model (+ alignment) steps before the SLAC schedule
    env_steps: int = 20_000  # budget: stop once the replay has inserted this many steps
    max_updates: int | None = None  # or after this many SLAC iterations
    publish_every: int = 10  # iterations between weight publications
    checkpoint_every: int = 200  # iterations between checkpoints
    train_log_every: int = 20  # updates averaged into one row of train.csv
    eval_every_steps: int = 2000  # env steps between evaluations (0: only at the end)
    eval_episodes: int = 5
    eval_seed: int = 10_000
    eval_workers: int = 2  # evaluation envs in worker processes, stepped in parallel
    video_episodes: int = 2  # the first episodes of each evaluation as mp4 (videos/); 0: none
    tensorboard: bool = True  # TensorBoard events in run_dir (vtt.learning.events)
    resume: bool = False  # continue from run_dir/checkpoints/latest.pt
    env_overrides: dict = field(default_factory=dict)  # the eval env's options (--env-set)

    def __post_init__(self) -> None:
        for name in ("publish_every", "checkpoint_every", "eval_episodes", "eval_workers",
                     "train_log_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"LearnerConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("min_env_steps", "pretrain_updates", "env_steps", "eval_every_steps",
                     "video_episodes"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"LearnerConfig.{name} must be >= 0, got {getattr(self, name)}")
