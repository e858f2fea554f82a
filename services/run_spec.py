"""The run spec: every role's config of one run, derived once from the run's knobs, for both
modes.

Local mode (`vtt local`): the knobs of one run (`LocalConfig`) and the three role configs
derived from them (`RunSpec.local`); `services/local/roles.py` builds the roles from those on
one session and runs them side by side:

    spec = RunSpec.local(cfg, agent_cfg, folder)
    roles = build(session, spec, registries)    # roles.replay, roles.learner, roles.actor
    result = roles.train(stop, progress_line, every_s=5.0)   # the learner's result

The distributed mode (`vtt up`): `RunSpec.distributed(up_cfg, ...)` derives the same configs
for the replay, the learner and each actor process; each process command turns its config
into its arguments (`services.commands.<role>.argv`) and back (`.config`), so the process
builds the very config the spec holds (tests/services/test_run_spec.py).

What the roles share is derived here and nowhere else: the replay's pacing (min size,
samples per insert, error buffer: `replay_pacing`), its window length (the
agent's), the periodic evaluation's seed (`eval_seed`), the run id and
folders, each actor's seeds; in local mode also the replay's capacity, the wall-clock
deadline (which spans resumed segments) and a resumed actor's seed stream (the learner's env
steps at its checkpoint, so that it sees new scenes). Only configs load with this module (no
torch, Zenoh or PyBullet), so `vtt up`'s supervisor builds its spec without them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from services.actor.config import ActorConfig
from services.builder import CHUNK_STEPS, parse_overrides
from services.learner.config import LearnerConfig
from services.replay.config import ReplayConfig
from vtt.config import ScheduleConfig, iteration_batches

EVAL_SEED_BASE = 10_000


def eval_seed(seed: int) -> int:
    """Reset seed of a run's first periodic evaluation episode (run seed `seed`)."""
    return EVAL_SEED_BASE + int(seed)


def replay_pacing(agent_cfg, updates_per_step: float, min_env_steps: int,
                  insert_steps: int) -> dict:
    """The replay's `min_size`, `samples_per_insert` and `error_buffer` (ReplayConfig's names)
    for a learner that waits for `min_env_steps` and then runs `updates_per_step` SLAC
    iterations per env step (each samples the batches of `vtt.config.iteration_batches`),
    with actors that insert up to `insert_steps` steps at once: one rule for local mode and
    the replay process `vtt up` starts. The replay serves nothing before a window of
    seq_len + 1 frames can exist; the error buffer is the tightest limiter tolerance that
    still lets an insert of `insert_steps` and any one batch proceed (the limiter's liveness
    condition n*spi + m <= 2*eb, doubled)."""
    if updates_per_step < 0:
        raise ValueError(f"updates_per_step must be >= 0, got {updates_per_step}")
    batches = iteration_batches(agent_cfg)
    spi = float(updates_per_step) * sum(batches.values())
    return {"min_size": max(int(min_env_steps), agent_cfg.seq_len + 1),
            "samples_per_insert": spi,
            "error_buffer": (max(1.0, spi, spi * insert_steps + 2 * max(batches.values()))
                             if spi else None)}


RUN = "local"  # the run id of local mode's one in-process session

# The learning recipe: what `vtt local` (--recipe learn, its default) and `vtt up` take for
# the flags left unset, and what the deploy files' pacing is checked against
# (tests/deploy/test_deploy_manifests.py). It is docs/RESULTS.md's ("Learning
# evidence"): half an iteration per env step, 1,000 random steps, 20 evaluation episodes
# every 1,000 env steps, and 300 model pre-training steps: against 1,000, the same three
# reach seeds ended at 0.44 / 0.40 / 0.56 held-out success instead of 0.17 / 0.20 / 0.32
# in 30 minutes (the SLAC iterations train the model too, and get the time instead). Reach
# also drops the alignment step: its scenes have no contact, the alignment logit stays at
# chance, and the step costs ~30% of an iteration. Reach's SAC lr is 1e-3 (the cpu preset's
# 3e-4 elsewhere): ~1,400 SAC updates in 30 minutes, and every reach run with 1e-3 (five, two
# seeds, three arms) ended above the 3e-4 run of its seed (0.61-0.75 against 0.49 on seed 0,
# 0.78-0.89 against 0.76 on seed 1). Reach's model batch is 16 windows (the cpu preset's 32
# elsewhere): a SLAC iteration takes ~0.6 s instead of ~1.0, 1.5x the iterations in 30
# minutes; the three seeds ended at 0.87 / 0.62 / 0.85 against 0.72 / 0.89 / 0.73 (the same
# mean, two seeds at 0.8 instead of one; docs/RESULTS.md).
# The same recipe holds the paper's dense tasks' pilots (experiments/pilot_dense.toml, with
# SAC lr 1e-3 and a model batch of 16 given there: measured on reach only, so not defaults).
LEARN_RECIPE = {"updates_per_step": 0.5, "min_steps": 1000, "pretrain": 300,
                "eval_every": 1000, "eval_episodes": 20, "final_eval_episodes": 100}
LEARN_TASK_OVERRIDES = {"reach": ["alignment_loss=false", "sac.lr=1e-3", "latent.batch_size=16",
                                  "sac.batch_size=32"]}

def local_threads() -> int:
    """`vtt local`'s torch threads: 2, or 1 on a host of 2 cores or fewer, where the second
    core is the actor's envs' and the evaluation worker's (on the 2-core AMD EPYC a 30-minute
    reach run made more SLAC iterations at 1 thread than at 2: docs/RESULTS.md, issue 32)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return 1 if cores <= 2 else 2


FINAL_EVAL_SEED = 1_000_000  # the final evaluation's first reset seed, for every run seed
DEFAULT_STEPS = 5000  # a local run's budget unless told: reach learns in ~15 min on 2 cores
UNLIMITED_STEPS = 10**9  # a timed run without a step budget: the clock is the budget


@dataclass
class LocalConfig:
    """One `vtt local` run. Its pacing is the learning recipe's (`LEARN_RECIPE`, as
    `UpConfig`'s); `LocalConfig.named` adds the task's measured agent overrides, or takes
    the smoke pacing. The other role fields take the roles' own defaults (ScheduleConfig,
    ActorConfig) except where local mode wants its own, marked "local:" below."""

    task: str = "reach"
    fusion: str = "vtt"  # vtt | concat | poe | mult
    preset: str = "cpu"
    env_steps: int = DEFAULT_STEPS  # local: budget, env steps over the run
    num_envs: int = 2  # local: E envs in the actor (2 cores), inference batched across them
    # the learning recipe's (LEARN_RECIPE)
    min_env_steps: int = LEARN_RECIPE["min_steps"]  # random collection before the first update
    pretrain_updates: int = LEARN_RECIPE["pretrain"]  # model steps before the SLAC schedule
    updates_per_step: float = LEARN_RECIPE["updates_per_step"]  # the replay's rate limiter
    eval_every_steps: int = LEARN_RECIPE["eval_every"]
    eval_episodes: int = LEARN_RECIPE["eval_episodes"]
    eval_workers: int = ScheduleConfig.eval_workers  # evaluation envs in worker processes
    video_episodes: int = ScheduleConfig.video_episodes  # each evaluation's first, as mp4
    tensorboard: bool = ScheduleConfig.tensorboard  # TensorBoard events in the run folder
    publish_every: int = 5  # local: iterations between weight publications
    checkpoint_every: int = 100  # local: iterations between checkpoints
    chunk_steps: int = ActorConfig.chunk_steps
    outbox_capacity: int = 8  # local: chunks; small, so the actor stays close to the learner
    replay_capacity: int | None = None  # steps; default min(env_steps, 100_000)
    run_root: str = "runs"
    run_dir: str | None = None  # default: a new runs/<task>-<fusion>-<timestamp>
    resume: bool = False  # continue the checkpoint in run_dir (or the newest matching run)
    metrics_port: int | None = None  # None: 9100 or the next free port; -1: none; 0: any
    threads: int = field(default_factory=local_threads)  # torch intra-op threads (per process)
    device: str = "cpu"
    seed: int = 0
    progress_every_s: float = 5.0
    max_updates: int | None = None
    agent_overrides: dict = field(default_factory=dict)  # e.g. {"sac": {"batch_size": 16}}
    env_overrides: dict = field(default_factory=dict)  # sim env options (--env-set), all envs
    env_workers: bool = ActorConfig.env_workers  # each actor env in a worker process (GIL)
    minutes: float | None = None  # wall-clock budget from the start (None: env_steps only)
    final_eval_episodes: int = LEARN_RECIPE["final_eval_episodes"]  # held-out, best.pt, at the end
    final_eval_seed: int = FINAL_EVAL_SEED
    persist_replay: bool = True  # the replay's chunks in <run_dir>/replay/, reloaded on resume
    demos: str | None = None  # a demonstration set (vtt demos record) mixed into every batch
    demo_ratio: float = 0.5  # the fraction of every model and SAC batch drawn from it

    def __post_init__(self) -> None:
        if self.minutes is not None and not self.minutes > 0:
            raise ValueError(f"minutes must be > 0, got {self.minutes}")
        if self.final_eval_episodes < 0:
            raise ValueError(f"final_eval_episodes must be >= 0, got {self.final_eval_episodes}")
        periodic = range(self.eval_seed, self.eval_seed + self.eval_episodes)
        final = range(self.final_eval_seed, self.final_eval_seed + self.final_eval_episodes)
        if final and periodic and max(periodic.start, final.start) < min(periodic.stop,
                                                                        final.stop):
            raise ValueError(
                f"the final evaluation's seeds {final.start}..{final.stop - 1} overlap the "
                f"periodic evaluation's {periodic.start}..{periodic.stop - 1}; they must be "
                f"held out (choose another final_eval_seed)")

    @property
    def eval_seed(self) -> int:
        """Reset seed of the periodic evaluation's first episode."""
        return eval_seed(self.seed)

    @classmethod
    def named(cls, name: str, **changes) -> LocalConfig:
        """A named run (`LOCAL_PRESETS`) with `changes` on top; what `vtt local --recipe
        NAME` builds from its flags, so `run_local(LocalConfig.named("reach-30min"))` trains
        what `vtt local --task reach --minutes 30` does. Every preset but "smoke" takes the
        learning recipe, the task's measured agent overrides (`LEARN_TASK_OVERRIDES`) under
        the given `agent_overrides` (a value given wins); "smoke" takes `smoke_pacing`."""
        if name not in LOCAL_PRESETS:
            raise ValueError(f"unknown local preset {name!r}; known: {sorted(LOCAL_PRESETS)}")
        knobs = {**LOCAL_PRESETS[name], **changes}
        if name == "smoke":
            paced = smoke_pacing(knobs.get("env_steps", DEFAULT_STEPS),
                                 knobs.get("minutes") is not None)
            knobs = {**paced, **knobs}
        else:
            recipe = parse_overrides(LEARN_TASK_OVERRIDES.get(knobs.get("task", cls.task), []))
            knobs["agent_overrides"] = merge(recipe, knobs.get("agent_overrides", {}))
        return cls(**knobs)


# Named local runs (`LocalConfig.named`, `vtt local --recipe`): the learning recipe as it
# is ("learn", README's first command: reach, 5,000 env steps), the 30-minute reach run of
# docs/RESULTS.md ("reach-30min": the clock is the budget), and the quick check that every
# part runs ("smoke": a twentieth of the updates, short evaluations, no held-out one; it does
# not learn).
LOCAL_PRESETS = {
    "learn": {},
    "reach-30min": {"task": "reach", "minutes": 30.0, "env_steps": UNLIMITED_STEPS},
    "smoke": {},
}


def smoke_pacing(env_steps: int, timed: bool) -> dict:
    """The smoke preset's knobs for a budget of `env_steps` (or a timed one)."""
    return {"updates_per_step": 0.05, "min_env_steps": min(500, env_steps // 4),
            "pretrain_updates": min(50, env_steps // 40),
            "eval_every_steps": 1000 if timed else max(1, env_steps // 4), "eval_episodes": 5,
            "final_eval_episodes": 0}


def merge(base: dict, over: dict) -> dict:
    """Nested dicts: `over`'s values on top of `base`'s (neither is changed)."""
    out = dict(base)
    for key, value in over.items():
        out[key] = (merge(out[key], value) if isinstance(value, dict)
                    and isinstance(out.get(key), dict) else value)
    return out


@dataclass
class UpConfig:
    """One `vtt up` run: the knobs of the distributed mode (`RunSpec.distributed`)."""

    task: str = "reach"
    fusion: str = "vtt"
    preset: str = "cpu"
    overrides: list[str] = field(default_factory=list)  # --set KEY=VALUE, every role
    actors: int = 2
    num_envs: int = 1  # envs per actor
    minutes: float | None = None  # None: until SIGINT/SIGTERM
    run: str = "up"  # the Zenoh run id
    run_root: str = "runs"
    run_dir: str | None = None
    seed: int = 0
    # the learning recipe's (LEARN_RECIPE)
    # (the names of LocalConfig and the learner's ScheduleConfig)
    min_env_steps: int = LEARN_RECIPE["min_steps"]  # random steps before updates, all actors
    pretrain_updates: int = LEARN_RECIPE["pretrain"]
    updates_per_step: float = LEARN_RECIPE["updates_per_step"]  # the replay's limiter
    eval_every_steps: int = LEARN_RECIPE["eval_every"]
    eval_episodes: int = LEARN_RECIPE["eval_episodes"]
    threads: int = 1  # torch threads per process
    progress_every_s: float = 10.0
    stop_timeout_s: float = 60.0
    ready_timeout_s: float = 180.0  # a loaded 2-core machine imports torch slowly
    router_port: int | None = None  # None: 7447 if free, else any free port
    tensorboard: bool = ScheduleConfig.tensorboard  # the learner's TensorBoard events
    video_episodes: int = ScheduleConfig.video_episodes  # each evaluation's first, as mp4
    resume: bool = False  # continue the run in run_dir (its up.json)
    demos: str | None = None  # a demonstration set the replay mixes into every batch
    demo_ratio: float = 0.5
    # the key the learner signs its weights with and the actors check them by; None: the
    # run folder's weights.key, made on the first start
    weights_key: str | None = None

    @property
    def agent_sets(self) -> list[str]:
        """The `--set` overrides every role builds its agent from: the learning recipe's for
        the task (LEARN_TASK_OVERRIDES), then `overrides`, so that a user's value wins."""
        recipe = [o for o in LEARN_TASK_OVERRIDES.get(self.task, []) if o not in self.overrides]
        return recipe + list(self.overrides)



@dataclass
class RunSpec:
    """Every role's config of one run: local mode's three roles, or `vtt up`'s processes."""

    agent: object  # vtt.config.AgentConfig
    replay: ReplayConfig
    learner: LearnerConfig
    actors: list[ActorConfig]
    minutes: float | None = None  # wall-clock budget of the whole run, resumed segments included

    @property
    def actor(self) -> ActorConfig:
        """Local mode's one actor."""
        return self.actors[0]

    @classmethod
    def local(cls, cfg: LocalConfig, agent_cfg, folder: Path) -> RunSpec:
        pacing = replay_pacing(agent_cfg, cfg.updates_per_step, cfg.min_env_steps,
                               cfg.chunk_steps * cfg.num_envs)
        replay = ReplayConfig(
            run=RUN, capacity_steps=cfg.replay_capacity or min(max(cfg.env_steps, 1000), 100_000),
            task=cfg.task, action_dim=agent_cfg.action_dim, seq_len=agent_cfg.seq_len, **pacing,
            data_dir=str(folder / "replay") if cfg.persist_replay else None, seed=cfg.seed,
            demos=cfg.demos, demo_ratio=cfg.demo_ratio)
        learner = LearnerConfig(
            run=RUN, task=cfg.task, run_dir=str(folder), min_env_steps=cfg.min_env_steps,
            pretrain_updates=cfg.pretrain_updates, env_steps=cfg.env_steps,
            max_updates=cfg.max_updates, publish_every=cfg.publish_every,
            checkpoint_every=cfg.checkpoint_every, eval_every_steps=cfg.eval_every_steps,
            eval_episodes=cfg.eval_episodes, eval_seed=cfg.eval_seed, resume=cfg.resume,
            eval_workers=cfg.eval_workers, env_overrides=dict(cfg.env_overrides),
            video_episodes=cfg.video_episodes, tensorboard=cfg.tensorboard)
        actor = ActorConfig(
            run=RUN, actor_id="local-0", task=cfg.task, num_envs=cfg.num_envs, seed=cfg.seed,
            chunk_steps=cfg.chunk_steps, outbox_capacity=cfg.outbox_capacity,
            env_overrides=dict(cfg.env_overrides), env_workers=cfg.env_workers)
        return cls(agent_cfg, replay, learner, [actor], cfg.minutes)

    @classmethod
    def distributed(cls, cfg: UpConfig, agent_cfg, folder: Path, random_steps_each: int,
                    seed_stream: int = 0, weights_key: str | None = None) -> RunSpec:
        """`vtt up`'s processes in `folder`: a replay paced for a chunk from every env of
        every actor at once, a learner in `folder/learner`, and `cfg.actors` actors (actor i
        seeded `seed * 100 + i`, from `seed_stream`, each owing `random_steps_each` random
        steps); the learner signs its weights with `weights_key` and the actors check them."""
        pacing = replay_pacing(agent_cfg, cfg.updates_per_step, cfg.min_env_steps,
                               CHUNK_STEPS * cfg.num_envs * cfg.actors)
        replay = ReplayConfig(run=cfg.run, task=cfg.task, seq_len=agent_cfg.seq_len,
                              data_dir=str(folder / "replay"), seed=cfg.seed,
                              demos=cfg.demos, demo_ratio=cfg.demo_ratio, **pacing)
        learner = LearnerConfig(
            run=cfg.run, task=cfg.task, run_dir=str(folder / "learner"),
            min_env_steps=cfg.min_env_steps, pretrain_updates=cfg.pretrain_updates,
            env_steps=10**9, eval_every_steps=cfg.eval_every_steps, eval_episodes=cfg.eval_episodes,
            eval_seed=eval_seed(cfg.seed), resume=cfg.resume, weights_key=weights_key,
            tensorboard=cfg.tensorboard, video_episodes=cfg.video_episodes)
        actors = [ActorConfig(run=cfg.run, actor_id=f"a{i}", task=cfg.task,
                              num_envs=cfg.num_envs, seed=cfg.seed * 100 + i,
                              seed_stream=seed_stream, chunk_steps=CHUNK_STEPS,
                              random_steps=random_steps_each, weights_key=weights_key)
                  for i in range(cfg.actors)]
        return cls(agent_cfg, replay, learner, actors, cfg.minutes)

