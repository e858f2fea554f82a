"""Deterministic evaluation episodes in an env of the learner's own, never a training env.

    ev = Evaluator("reach", agent_cfg, episodes=5, seed=10_000)
    result = ev.evaluate(agent.actor_weights())   # {"success_rate", "mean_return", ...}

Each evaluation replays the same `episodes` start states (reset seeds seed, seed+1, ...),
acting with the policy's mean (explore=False), so two evaluations of the same weights give
the same numbers. Tasks with a training curriculum (door) are evaluated without it.
`progress(done, episodes, successes)` (optional) is called after every episode.

`evaluate_checkpoint(path, ...)` is the whole of `vtt eval` and of `vtt local`'s final
evaluation: load a checkpoint (a file, or a run folder's best.pt / latest.pt), evaluate it,
and optionally the random policy on the same episodes.
"""

from __future__ import annotations

import time

import numpy as np

EVAL_OVERRIDES = {"door": {"curriculum": False}}


class Evaluator:
    def __init__(self, task: str, agent_cfg, episodes: int = 5, seed: int = 10_000,
                 max_steps: int | None = None, env_overrides: dict | None = None):
        from vtt import envs
        from vtt.policy import Policy

        if episodes < 1:
            raise ValueError(f"eval episodes must be >= 1, got {episodes}")
        overrides = {**EVAL_OVERRIDES.get(task, {}), **(env_overrides or {})}
        self.env = envs.make(task, seed=seed, **overrides)
        self.policy = Policy(agent_cfg, num_envs=1, seed=seed)
        self.task = task
        self.episodes = episodes
        self.seed = seed
        self.max_steps = max_steps or self.env.max_episode_steps

    def evaluate(self, weights, progress=None) -> dict:
        """Run the evaluation episodes with `weights` ({'encoder.*', 'actor.*': tensor})."""
        self.policy.load_weights(weights)

        def act(obs, _rng):
            return self.policy.act([obs], explore=False)[0]

        return self._episodes(act, reset_policy=True, progress=progress)

    def evaluate_random(self, progress=None) -> dict:
        """The same episodes with uniform random actions: the baseline to beat."""
        shape = self.env.action_space.shape

        def act(_obs, rng):
            return rng.uniform(-1.0, 1.0, shape).astype(np.float32)

        return self._episodes(act, reset_policy=False, progress=progress)

    def _episodes(self, act, reset_policy: bool, progress=None) -> dict:
        t0 = time.perf_counter()
        returns, successes, lengths = [], [], []
        for k in range(self.episodes):
            obs, _ = self.env.reset(seed=self.seed + k)
            rng = np.random.default_rng(self.seed + k)
            if reset_policy:
                self.policy.reset()
            total, success, steps = 0.0, False, 0
            for steps in range(1, self.max_steps + 1):  # noqa: B007 - steps used below
                obs, reward, terminated, truncated, info = self.env.step(act(obs, rng))
                total += float(reward)
                success = success or bool(info.get("success", False))
                if terminated or truncated:
                    break
            returns.append(total)
            successes.append(float(success))
            lengths.append(steps)
            if progress is not None:
                progress(k + 1, self.episodes, int(sum(successes)))
        return {
            "success_rate": float(np.mean(successes)),
            "mean_return": float(np.mean(returns)),
            "mean_length": float(np.mean(lengths)),
            "episodes": self.episodes,
            "eval_s": time.perf_counter() - t0,
        }

    def close(self) -> None:
        self.env.close()


def evaluate_checkpoint(path, which: str | None = None, task: str | None = None,
                        episodes: int = 10, seed: int = 20_000, random: bool = False,
                        progress=None, env_sets: list[str] | None = None) -> dict:
    """Evaluate a checkpoint (a file, or a run folder: `which` = "best", "latest" or None,
    best when present) over `episodes` deterministic episodes from reset seed `seed` on, in a
    fresh env of its task; with `random`, the uniform random policy on the same episodes too.
    The env gets the options the run recorded (the learner's `env_overrides`), then
    `env_sets` (`--env-set KEY=VALUE` strings) on top.

    `progress(label, done, episodes, successes)` is called after every episode (label
    "policy" or "random"). Returns {"success_rate", "mean_return", "mean_length", "episodes",
    "eval_s", "task", "checkpoint", "which", "seed", "learner_step", "weights_version",
    "env_steps", "best_eval"} and, with `random`, "random_success_rate", "random_return".
    """
    from services.learner.checkpoint import BEST, LATEST, load_checkpoint, resolve
    from vtt.agent import SlacAgent
    from vtt.config import from_dict

    file = resolve(path, which)
    state = load_checkpoint(file)
    agent_cfg = from_dict(state["config"])
    agent_cfg.device = "cpu"
    task = task or state.get("learner", {}).get("task")
    if not task:
        raise ValueError(f"checkpoint {file} names no task; pass one")
    from vtt.envs import parse_env_sets

    env_overrides = {**state.get("learner", {}).get("env_overrides", {}),
                     **parse_env_sets(task, env_sets)}
    agent = SlacAgent(agent_cfg)
    agent.load_state_dict(state["agent"])

    def report(label):
        return None if progress is None else (lambda d, n, s: progress(label, d, n, s))

    ev = Evaluator(task, agent_cfg, episodes=episodes, seed=seed, env_overrides=env_overrides)
    try:
        result = ev.evaluate(agent.actor_weights(), progress=report("policy"))
        if random:
            base = ev.evaluate_random(progress=report("random"))
            result |= {"random_success_rate": base["success_rate"],
                       "random_return": base["mean_return"]}
    finally:
        ev.close()
    best = state.get("best")
    return result | {
        "task": task, "checkpoint": str(file), "env_overrides": env_overrides,
        "which": {BEST: "best", LATEST: "latest"}.get(file.name, "file"),
        "seed": int(seed),
        "learner_step": int(state["counters"]["learner_step"]),
        "weights_version": int(state["counters"]["weights_version"]),
        "env_steps": int(state.get("env_steps", 0)),
        "best_eval": None if best is None else dict(best),
    }
