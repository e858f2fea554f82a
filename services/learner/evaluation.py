"""Deterministic evaluation episodes in an env of the learner's own, never a training env.

    ev = Evaluator("reach", agent_cfg, episodes=5, seed=10_000)
    result = ev.evaluate(agent.actor_weights())   # {"success_rate", "mean_return", ...}

Each evaluation replays the same `episodes` start states (reset seeds seed, seed+1, ...),
acting with the policy's mean (explore=False), so two evaluations of the same weights give
the same numbers. Tasks with a training curriculum (door) are evaluated without it.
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

    def evaluate(self, weights) -> dict:
        """Run the evaluation episodes with `weights` ({'encoder.*', 'actor.*': tensor})."""
        self.policy.load_weights(weights)

        def act(obs, _rng):
            return self.policy.act([obs], explore=False)[0]

        return self._episodes(act, reset_policy=True)

    def evaluate_random(self) -> dict:
        """The same episodes with uniform random actions: the baseline to beat."""
        shape = self.env.action_space.shape

        def act(_obs, rng):
            return rng.uniform(-1.0, 1.0, shape).astype(np.float32)

        return self._episodes(act, reset_policy=False)

    def _episodes(self, act, reset_policy: bool) -> dict:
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
        return {
            "success_rate": float(np.mean(successes)),
            "mean_return": float(np.mean(returns)),
            "mean_length": float(np.mean(lengths)),
            "episodes": self.episodes,
            "eval_s": time.perf_counter() - t0,
        }

    def close(self) -> None:
        self.env.close()
