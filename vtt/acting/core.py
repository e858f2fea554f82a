"""The actor core: step E envs of one task with the latest weights and hand every chunk of K
steps to an adder.

    core = ActorCore(envs, agent_cfg, adder, chunk_steps=16, random_steps=1000, seed=0)
    core.offer(version, arrays)         # any thread: newer weights, swapped in between steps
    core.run(stop, max_steps=1000)      # the calling thread steps the envs

One env loop (`vtt.env_loop.EnvLoop`) over all E envs: the policy encodes only the newest
frame of every env in one batch (`vtt.policy.Policy`), each env's steps are cut into chunks
(`EpisodeChunker`), and each chunk goes to `adder.add(chunk, policy_version, stop)`, which may
block (the actor service's outbox does: backpressure). Until weights arrive, and for the first
`random_steps` steps, the actions are uniform random (the initial collection phase); such
chunks carry policy version 0, later ones the version that chose their actions. When the loop
ends, every env's steps not yet in a chunk go out as one, so no step taken is lost.

The vision-touch guard (`vtt.guard`): with a fusion that has an alignment head, every policy
step's alignment and contact logits (from the same encoder forward) become a smoothed
misalignment score per env, reported to the observer. With an armed `guard` (a threshold),
an env whose smoothed score stays above it for `k` steps is held: it gets a zero action
(no displacement: the robot env commands its measured pose) for one last step, which ends the
episode as truncated with `info["end_reason"] = "misalignment"`; the stop is logged and
counted. The guard's frozen-image rule (`frozen_k`) holds an env the same way when its frames
repeat bit for bit for `frozen_k` steps (`end_reason` "frozen_image"). Arming a guard on a
fusion without an alignment head raises `GuardError`.

Episode ids start from the wall clock in microseconds, so a restarted actor continues above
its old numbers, as the replay's dedupe requires. What the core tells the outside (steps,
episodes, inference time, weights loaded) goes to an `ActorObserver`; the service's metrics
are one.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Protocol

import numpy as np

from vtt.acting.chunker import EpisodeChunker
from vtt.env_loop import EnvLoop
from vtt.guard import FROZEN_REASON, Guard, GuardConfig, check_fusion
from vtt.policy import Policy

log = logging.getLogger(__name__)


def env_seeds(seed: int, num_envs: int, seed_stream: int = 0) -> list[int]:
    """The E envs' reset seeds: seed * 1000 + i on a fresh run; on a resumed one
    (`seed_stream` > 0, its env steps so far) seeds drawn from (seed, seed_stream), new for
    each resume point, so a resumed actor does not replay the first segment's scenes."""
    if seed_stream < 0:
        raise ValueError(f"seed_stream must be >= 0, got {seed_stream}")
    if seed_stream == 0:
        return [seed * 1000 + i for i in range(num_envs)]
    state = np.random.SeedSequence([seed, seed_stream]).generate_state(num_envs)
    return [int(x) for x in state]


def noise_seed(seed: int, seed_stream: int = 0) -> int:
    """The exploration noise's seed (policy sampling and random-phase actions)."""
    if seed_stream < 0:
        raise ValueError(f"seed_stream must be >= 0, got {seed_stream}")
    if seed_stream == 0:
        return seed
    return int(np.random.SeedSequence([seed, seed_stream, 1]).generate_state(1)[0])


class Adder(Protocol):
    """Where the core's chunks go: `add` may block while the receiver is full; once `stop` is
    set it must take the chunk without waiting (its steps were taken)."""

    def add(self, chunk: dict, policy_version: int, stop: threading.Event) -> None: ...


class ChunkList:
    """An adder that keeps every chunk in memory, with the version that acted: for an actor
    whose consumer shares its process (or a test)."""

    def __init__(self) -> None:
        self.chunks: list[tuple[dict, int]] = []

    def add(self, chunk: dict, policy_version: int, stop: threading.Event) -> None:
        self.chunks.append((chunk, int(policy_version)))


class ActorObserver:
    """What an actor core tells whoever watches it (the service's metrics); each a no-op."""

    def step(self) -> None: ...
    def episode(self, episode_return: float, success: bool, mean_return: float,
                mean_success: float) -> None: ...
    def inference(self, seconds: float) -> None: ...
    def weights(self, version: int) -> None: ...
    def rejected(self, reason: str) -> None: ...
    def tick(self, steps: int) -> None: ...  # once per pass of the loop
    def misalignment(self, smoothed: list[float]) -> None: ...  # per policy step, per env
    def guard_stop(self, reason: str) -> None: ...


class ActorCore:
    """See the module docstring."""

    def __init__(self, envs: list, agent_cfg, adder: Adder, *, chunk_steps: int = 16,
                 random_steps: int = 0, explore: bool = True, seed: int = 0,
                 observer: ActorObserver | None = None, guard: GuardConfig | None = None):
        if random_steps < 0:
            raise ValueError(f"random_steps must be >= 0, got {random_steps}")
        self.envs = list(envs)
        self.num_envs = len(self.envs)
        self.adder = adder
        self.chunk_steps = int(chunk_steps)
        EpisodeChunker(self.chunk_steps)  # checks it
        self.random_steps = int(random_steps)
        self.explore = explore
        self.observer = observer or ActorObserver()
        if guard is not None and guard.active:
            check_fusion(agent_cfg.fusion.name)
        self.policy = Policy(agent_cfg, num_envs=self.num_envs, seed=seed)
        self.guard = (Guard(guard or GuardConfig(), self.num_envs)
                      if self.policy.has_alignment_head else None)
        self._contact = [False] * self.num_envs  # the measured contact of each env's obs
        self._hold = [False] * self.num_envs  # tripped: this step is the hold that ends it
        self._hold_reason: list[str | None] = [None] * self.num_envs
        self.guard_stops = 0
        self.rng = np.random.default_rng(seed)
        self.action_dim = int(agent_cfg.action_dim)
        self._next_episode = time.time_ns() // 1000
        self.version = 0  # weights version acting now (0: none yet)
        self._pending: tuple[int, dict] | None = None  # offered, not yet loaded
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self.steps = 0
        self.episodes = 0
        self.successes = 0  # episodes that ended in success, since this core started
        self.touching_steps = 0  # steps whose observation is in contact (info["contact"])
        self.versions_seen: list[int] = []
        self.returns: deque = deque(maxlen=20)
        self.success: deque = deque(maxlen=20)

    # ------------------------------------------------------------------ weights
    @property
    def newest_version(self) -> int:
        """The newest version offered (loaded or still pending)."""
        with self._lock:
            return self._pending[0] if self._pending else self.version

    def offer(self, version: int, arrays: dict) -> bool:
        """Weights for the loop to swap in before its next step, kept if newer than the newest
        offered so far (any thread). True if kept."""
        with self._lock:
            have = self._pending[0] if self._pending else self.version
            if version <= have:
                return False
            self._pending = (int(version), arrays)
            return True

    def _maybe_load_weights(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is None:
            return
        version, arrays = pending
        try:
            self.policy.load_weights(arrays)
        except ValueError as exc:
            log.error("weights v%d do not fit this actor's policy: %s", version, exc)
            self.observer.rejected("bad_shape")
            return
        if self.version == 0:
            self.policy.reset()  # histories start fresh with the first real policy
        self.version = version
        self.versions_seen.append(version)
        self.observer.weights(version)

    # ------------------------------------------------------------------ the env loop
    def halt(self) -> None:
        """End `run` at its next step (any thread)."""
        self._halt.set()

    def run(self, stop: threading.Event | None = None, max_steps: int | None = None) -> None:
        """Step the envs until `stop` is set, `halt()` is called or `max_steps` env steps
        (over all envs) are taken."""
        stop = stop or threading.Event()
        e = self.num_envs
        chunkers = [EpisodeChunker(self.chunk_steps) for _ in range(e)]
        loop = EnvLoop(self.envs)
        ep_versions = [0] * e
        for i in range(e):
            self._start_episode(loop, chunkers, i)
        self.policy.reset()
        while not stop.is_set() and not self._halt.is_set():
            if max_steps is not None and self.steps >= max_steps:
                break
            self._maybe_load_weights()
            actions, version = self._act(loop.obs)
            for t in loop.step(actions):
                i = t.slot
                ep_versions[i] = version
                truncated, ended = t.truncated, t.ended
                if self._hold[i]:  # the guard's hold step ends the episode
                    truncated, ended = not t.terminated, True
                    t.info["end_reason"] = self._hold_reason[i]
                self._contact[i] = bool(t.info.get("contact", False))
                self.touching_steps += self._contact[i]
                chunk = chunkers[i].add(t.action, t.reward, t.terminated, truncated, t.obs,
                                        t.info.get("contact", False))
                if chunk is not None:
                    self.adder.add(chunk, ep_versions[i], stop)
                self.steps += 1
                self.observer.step()
                if ended:
                    # the episode's last step decides its success, as the actor always counted
                    self._episode_end(t.episode_return, bool(t.info.get("success", False)))
                    self._start_episode(loop, chunkers, i)
                    self.policy.reset(i)
            self.observer.tick(self.steps)
        for i, chunker in enumerate(chunkers):  # no step taken is left unsent
            chunk = chunker.flush()
            if chunk is not None:
                self.adder.add(chunk, ep_versions[i], stop)

    def _start_episode(self, loop: EnvLoop, chunkers: list, i: int) -> None:
        o, info = loop.reset(i)
        chunkers[i].reset(self._new_episode(), o, info.get("contact", False))
        self._contact[i] = bool(info.get("contact", False))
        self._hold[i] = False
        self._hold_reason[i] = None
        if self.guard is not None:
            self.guard.reset(i)

    def _watch(self, actions: np.ndarray, obs: list[dict]) -> None:
        """The guard on the last act's heads (and frames): scores to the observer, holds for
        trips."""
        heads = self.policy.heads()
        if self.guard is None or heads is None:
            return
        frames = [o["rgb"] for o in obs] if self.guard.cfg.frozen_k > 0 else None
        _, trips = self.guard.update(heads[0], heads[1], self._contact, frames)
        self.observer.misalignment(list(self.guard.last))
        for i, trip in enumerate(trips):
            if trip and not self._hold[i]:
                reason = self.guard.reason[i]
                self._hold[i] = True
                self._hold_reason[i] = reason
                actions[i] = 0.0
                self.guard_stops += 1
                self.observer.guard_stop(reason)
                if reason == FROZEN_REASON:
                    log.warning("guard: env %d held, episode ended (%s): the same frame for "
                                "%d steps", i, reason, self.guard.same[i])
                    continue
                low = self.guard.cfg.low
                log.warning("guard: env %d held, episode ended (%s): smoothed score %.3f "
                            "outside (%s, %.3f] for %d steps", i, reason,
                            self.guard.last[i], "-" if low is None else f"{low:.3f}",
                            self.guard.cfg.threshold, self.guard.cfg.k)

    def _act(self, obs: list[dict]) -> tuple[np.ndarray, int]:
        """Actions (E, A) for the current observations and the weights version behind them."""
        e, a = self.num_envs, self.action_dim
        random_phase = self.version == 0 or self.steps < self.random_steps
        if self.version == 0:
            return self.rng.uniform(-1.0, 1.0, (e, a)).astype(np.float32), 0
        t0 = time.perf_counter()
        actions = self.policy.act(obs, explore=self.explore)
        self.observer.inference(time.perf_counter() - t0)
        version = self.version
        if random_phase:
            actions = self.rng.uniform(-1.0, 1.0, (e, a)).astype(np.float32)
            version = 0
        self._watch(actions, obs)
        if random_phase or any(self._hold):
            self.policy.observe(actions)
        return actions, version

    def _new_episode(self) -> int:
        self._next_episode += 1
        return self._next_episode

    def _episode_end(self, ret: float, success: bool) -> None:
        self.episodes += 1
        self.successes += bool(success)
        self.returns.append(ret)
        self.success.append(float(success))
        self.observer.episode(ret, success, float(np.mean(self.returns)),
                              float(np.mean(self.success)))

    def summary(self) -> dict:
        return {
            "env_steps": self.steps,
            "episodes": self.episodes,
            "successes": self.successes,
            "touching_share": self.touching_steps / self.steps if self.steps else None,
            "policy_version": self.version,
            "versions_received": len(self.versions_seen),
            "return_mean20": float(np.mean(self.returns)) if self.returns else None,
            "success_mean20": float(np.mean(self.success)) if self.success else None,
            "guard_stops": self.guard_stops,
        }
