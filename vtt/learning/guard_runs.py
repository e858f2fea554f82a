"""Episodes that record the guard's inputs, for `vtt guard calibrate` and `vtt bench guard`.

    cfg, weights, meta = load_actor("runs/<run>")          # a run folder or a checkpoint file
    episodes = guard_episodes(cfg, weights, "pushing", seeds=[40_000, 40_001],
                              env_overrides={"fault": "frozen"})
    # each: {"seed", "length", "align", "contact_logit", "contact", "same_frame", "end",
    #        "success"}

Each episode runs in one env in this process with the policy's mean action (as an
evaluation does), seeds in order, so an env's episode k-1 is the `swapped` fault's donor of
episode k. `align` and `contact_logit` are the alignment and contact logits of the frame the
policy acted on at each step (the reset frame first; from the act's own encoder forward,
`Policy.heads`), `contact` the measured contact label of that frame. The envs are made with
the run's recorded env options and `env_overrides` on top.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from vtt import envs
from vtt.agent import SlacAgent
from vtt.config import AgentConfig, from_dict
from vtt.guard import check_fusion
from vtt.learning.checkpoint import load_checkpoint, resolve
from vtt.learning.evaluation import EVAL_OVERRIDES
from vtt.policy import Policy


def load_actor(path, which: str | None = None) -> tuple[AgentConfig, dict, dict]:
    """(agent config, actor weights, {"task", "env_overrides", "checkpoint", "env_steps"}) of
    a checkpoint file or a run folder (best.pt when present, as `vtt eval`)."""
    file = resolve(path, which)
    state = load_checkpoint(file)
    cfg = from_dict(state["config"])
    cfg.device = "cpu"
    agent = SlacAgent(cfg)
    agent.load_state_dict(state["agent"])
    learner = state.get("learner", {})
    return cfg, agent.actor_weights(), {
        "task": learner.get("task"), "env_overrides": dict(learner.get("env_overrides", {})),
        "checkpoint": str(file), "env_steps": int(state.get("env_steps", 0)),
        "learner_step": int(state.get("counters", {}).get("learner_step", 0)),
        "best_eval": state.get("best")}


def guard_episodes(cfg: AgentConfig, weights, task: str, seeds: Sequence[int],
                   env_overrides: dict | None = None, max_steps: int | None = None,
                   progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Run one episode per seed and record the guard's inputs at every step (see above)."""
    check_fusion(cfg.fusion.name)
    overrides = {**EVAL_OVERRIDES.get(task, {}), **(env_overrides or {})}
    env = envs.make(task, **overrides)
    policy = Policy(cfg, num_envs=1, seed=0)
    policy.load_weights(weights)
    limit = max_steps or env.max_episode_steps
    out = []
    try:
        for n, seed in enumerate(seeds):
            obs, info = env.reset(seed=int(seed))
            policy.reset()
            align, contact_logit, contact, same = [], [], [], []
            previous = None
            end, success = "time", False
            for _ in range(limit):
                action = policy.act({"rgb": obs["rgb"][None], "wrench": obs["wrench"][None]},
                                    explore=False)[0]
                a, c = policy.heads()
                align.append(float(a[0]))
                contact_logit.append(float(c[0]))
                contact.append(float(bool(info.get("contact", False))))
                same.append(previous is not None and np.array_equal(obs["rgb"], previous))
                previous = np.array(obs["rgb"], copy=True)
                obs, _, terminated, truncated, info = env.step(action)
                success = success or bool(info.get("success", False))
                if terminated or truncated:
                    end = "terminated" if terminated else "truncated"
                    break
            out.append({"seed": int(seed), "length": len(align), "align": np.array(align),
                        "contact_logit": np.array(contact_logit), "contact": np.array(contact),
                        "same_frame": np.array(same, bool), "end": end, "success": success})
            if progress is not None:
                progress(n + 1, len(seeds))
    finally:
        env.close()
    return out
