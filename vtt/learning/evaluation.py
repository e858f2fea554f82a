"""Deterministic evaluation episodes in an env of the learner's own, never a training env.

    ev = Evaluator("reach", agent_cfg, episodes=5, seed=10_000)
    result = ev.evaluate(agent.actor_weights())   # {"success_rate", "mean_return", ...}

Each evaluation replays the same `episodes` start states (reset seeds seed, seed+1, ...),
acting with the policy's mean (explore=False), so two evaluations of the same weights give
the same numbers. Tasks with a training curriculum (door) are evaluated without it: every
periodic and final evaluation of door starts it closed, as the reference evaluates it
(`EVAL_OVERRIDES`; `--env-set curriculum=true` on `vtt eval` evaluates from the training
start instead). `env_overrides` holds the options the evaluation envs were made with, and
each episode's record its start (`start`: the reset info's `START_KEYS`, e.g. the door's
hinge angle).
`progress(done, episodes, successes)` (optional) is called after every episode.

`workers` W: with 1, one env in this process, episodes one after another. With W > 1, W
envs in worker processes (`vtt.envs.worker.ProcessEnv`: PyBullet holds the GIL, so only
processes step in parallel) and one policy batched over them: each slot starts the next
episode index (k, reset seed seed + k) when its episode ends, all slots step together, and a
slot left idle near the end passes its last observation to the batch and its action is
dropped. The results are gathered by episode index: for the same weights and W the figures
are the same on every call, and the random baseline (rng seeded seed + k per episode, as
with W = 1) gives exactly the W = 1 figures. The policy's figures may differ from W = 1's in
the last bits (a batch of W frames through the encoder instead of one).
`record` K: the policy's episodes 0..K-1 keep what the agent saw (the rgb and wrench after
the reset and after each step) and the actions it took, in `last_recordings` (one dict per
episode, with its index, seed, success, return and length), from which
`vtt.learning.video` draws the evaluation videos; the random baseline records nothing.
`last_episodes` holds the latest evaluation's per-episode returns, successes and lengths,
in episode order, with where each episode's object started (`object_xy`: the xy of the reset
info's `block_pos` or `hole_pos`, None for a task without one), where the hand ended
(`final_hand`, xyz) and the way it went (`hand_path`: its xy after the reset and after each
step): `episode_records` turns them into one record per episode, which `vtt viz outcomes`
draws over the table. With a fusion that has an alignment head each record also holds
`misalignment`: the mean and the largest smoothed (window 5) guard score of its steps
(`vtt.guard`; None for concat and poe).

Every evaluation takes an optional `stop` event, checked at each step: once it is set the
evaluation raises `EvaluationStopped` (a stopping learner or `vtt local` does not wait for
the rest of its episodes).

`evaluate_checkpoint(path, ...)` is the whole of `vtt eval`: load a checkpoint (a file, or a
run folder's best.pt / latest.pt), evaluate it, and optionally the random policy on the same
episodes. `held_out_evaluation(folder, ...)` is `vtt local`'s final evaluation: that, on
held-out seeds, with progress lines and final_eval.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from vtt import envs
from vtt.agent import SlacAgent
from vtt.config import from_dict
from vtt.env_loop import EnvLoop
from vtt.envs import parse_env_sets
from vtt.envs.worker import start_envs
from vtt.guard import GuardConfig, smooth, step_scores
from vtt.learning import baseline_cache
from vtt.learning.checkpoint import BEST, LATEST, load_checkpoint, resolve, write_json
from vtt.policy import Policy

EVAL_OVERRIDES = {"door": {"curriculum": False}}
DEFAULT_WORKERS = 2
# reset-info keys naming the position of the object an episode is about, first match wins
OBJECT_KEYS = ("block_pos", "hole_pos")
# reset-info keys that say how an episode started besides its object's place
START_KEYS = ("hinge_angle",)


def object_xy(info: dict) -> list[float] | None:
    """The xy (m) of the episode's object in a reset info, None when the task names none."""
    for key in OBJECT_KEYS:
        if key in info:
            pos = np.asarray(info[key], dtype=float)
            return [round(float(pos[0]), 4), round(float(pos[1]), 4)]
    return None


def start_state(info: dict) -> dict | None:
    """The reset info's `START_KEYS` (rounded), None when the task reports none."""
    got = {key: round(float(info[key]), 4) for key in START_KEYS if key in info}
    return got or None


def hand_xy(ee_pos) -> list[float]:
    """The hand's xy (m) as a path point: millimetres are enough to draw it."""
    return [round(float(ee_pos[0]), 3), round(float(ee_pos[1]), 3)]


def episode_records(last_episodes: dict, seed: int) -> list[dict]:
    """One record per episode of an evaluation's `last_episodes`: its reset seed, success,
    return, length, the object's start xy, the hand's final xyz and its xy path (after the
    reset and after every step; None where the env reports no hand position) and its start
    (`start_state`)."""
    e = last_episodes
    paths = e.get("hand_path") or [None] * len(e["returns"])
    starts = e.get("start") or [None] * len(e["returns"])
    scores = e.get("misalignment") or [None] * len(e["returns"])
    return [{"seed": seed + k, "success": bool(e["successes"][k]),
             "return": round(float(e["returns"][k]), 4), "length": int(e["lengths"][k]),
             "object_xy": e["object_xy"][k], "final_hand": e["final_hand"][k],
             "hand_path": paths[k], "start": starts[k], "misalignment": scores[k]}
            for k in range(len(e["returns"]))]


def score_summary(scores: list[float]) -> dict | None:
    """An episode's guard scores as its record's `misalignment` (None without any)."""
    if not scores:
        return None
    return {"mean": round(float(np.mean(scores)), 4),
            "max_smoothed": round(float(smooth(scores, GuardConfig().window).max()), 4)}


class EvaluationStopped(Exception):
    """The `stop` event was set during an evaluation: it has no result."""


class Evaluator:
    def __init__(self, task: str, agent_cfg, episodes: int = 5, seed: int = 10_000,
                 max_steps: int | None = None, env_overrides: dict | None = None,
                 workers: int = DEFAULT_WORKERS, record: int = 0):
        if episodes < 1:
            raise ValueError(f"eval episodes must be >= 1, got {episodes}")
        if workers < 1:
            raise ValueError(f"eval workers must be >= 1, got {workers}")
        if record < 0:
            raise ValueError(f"recorded eval episodes must be >= 0, got {record}")
        self.record = record
        overrides = {**EVAL_OVERRIDES.get(task, {}), **(env_overrides or {})}
        self.env_overrides = dict(overrides)
        self.workers = workers
        if workers == 1:  # the one slot: an env in this process
            self.envs: list = [envs.make(task, seed=seed, **overrides)]
        else:  # no more slots than episodes
            self.envs = start_envs(task, [seed] * min(workers, episodes), **overrides)
        self.env = self.envs[0]
        try:
            self.policy = Policy(agent_cfg, num_envs=len(self.envs), seed=seed)
        except BaseException:
            self.close()
            raise
        self.task = task
        self.episodes = episodes
        self.seed = seed
        self.max_steps = max_steps or self.env.max_episode_steps
        self.loop = EnvLoop(self.envs, self.max_steps)
        self.last_episodes: dict | None = None
        self.last_recordings: list[dict] = []
        self._scores: list[list[float]] = [[] for _ in self.envs]  # guard scores per slot

    def evaluate(self, weights, progress=None, stop=None) -> dict:
        """Run the evaluation episodes with `weights` ({'encoder.*', 'actor.*': tensor})."""
        self.policy.load_weights(weights)

        def act_all(obs_list, _rngs):
            actions = list(self.policy.act(obs_list, explore=False))
            heads = self.policy.heads()
            if heads is not None:
                for slot, score in enumerate(step_scores(heads[0])):
                    self._scores[slot].append(float(score))
            return actions

        return self._parallel_episodes(act_all, reset_policy=True, progress=progress,
                                       stop=stop, record=self.record)

    def evaluate_random(self, progress=None, stop=None) -> dict:
        """The same episodes with uniform random actions: the baseline to beat."""
        shape = self.env.action_space.shape

        def act_all(_obs_list, rngs):  # an idle slot (rng None) draws nothing
            return [None if rng is None else rng.uniform(-1.0, 1.0, shape).astype(np.float32)
                    for rng in rngs]

        return self._parallel_episodes(act_all, reset_policy=False, progress=progress,
                                       stop=stop)

    def _parallel_episodes(self, act_all, reset_policy: bool, progress=None,
                           stop=None, record: int = 0) -> dict:
        """Episodes 0..N-1 over the slots of `self.envs`, stepped together. `act_all(obs_list,
        rngs)` gives one action per slot; an idle slot's rng is None and its action unused.
        Episodes 0..record-1 keep their frames, wrenches and actions (`last_recordings`)."""
        t0 = time.perf_counter()
        loop, n = self.loop, self.episodes
        returns, successes, lengths = [0.0] * n, [0.0] * n, [0] * n
        objects: list = [None] * n
        starts: list = [None] * n
        hands: list = [None] * n
        paths: list[list] = [[] for _ in range(n)]  # the hand's xy after reset and each step
        scores: list = [None] * n
        episode: list[int | None] = [None] * len(loop)  # the episode index each slot runs
        rngs: list = [None] * len(loop)
        next_k, done, succeeded = 0, 0, 0
        frames: dict[int, dict] = {}  # episode -> its observations and actions so far

        def keep(k: int, obs: dict, action=None) -> None:
            if k in frames:
                frames[k]["rgb"].append(np.array(obs["rgb"], dtype=np.uint8))
                frames[k]["wrench"].append(np.array(obs["wrench"], dtype=np.float32))
                if action is not None:
                    frames[k]["action"].append(np.array(action, dtype=np.float32))

        def start(slot: int) -> None:
            nonlocal next_k
            if next_k >= n:  # no episode left: the slot idles, keeping its last obs
                episode[slot], rngs[slot] = None, None
                loop.idle(slot)
                return
            k, next_k = next_k, next_k + 1
            obs, info = loop.reset(slot, seed=self.seed + k)
            if k < record:
                frames[k] = {"rgb": [], "wrench": [], "action": []}
                keep(k, obs)
            objects[k] = object_xy(info)
            starts[k] = start_state(info)
            if "ee_pos" in info:
                paths[k].append(hand_xy(info["ee_pos"]))
            rngs[slot] = np.random.default_rng(self.seed + k)
            self._scores[slot] = []
            if reset_policy:
                self.policy.reset(slot)
            episode[slot] = k

        for slot in range(len(loop)):
            start(slot)
        while done < n:
            if stop is not None and stop.is_set():
                raise EvaluationStopped(f"stopped after {done} of {n} episodes")
            for t in loop.step(act_all(loop.obs, rngs)):
                k = episode[t.slot]
                if k is not None and "ee_pos" in t.info:
                    paths[k].append(hand_xy(t.info["ee_pos"]))
                if k is not None:
                    keep(k, t.obs, t.action)
                if not t.ended:
                    continue
                # slot order: which slot runs which episode is deterministic
                returns[k], successes[k], lengths[k] = (t.episode_return, float(t.success),
                                                        t.episode_steps)
                if "ee_pos" in t.info:
                    hands[k] = [round(float(v), 4) for v in t.info["ee_pos"]]
                scores[k] = score_summary(self._scores[t.slot])
                done += 1
                succeeded += int(t.success)
                if progress is not None:
                    progress(done, n, succeeded)
                start(t.slot)
        self.last_episodes = {"returns": returns, "successes": successes, "lengths": lengths,
                              "object_xy": objects, "start": starts, "final_hand": hands,
                              "hand_path": [path or None for path in paths],
                              "misalignment": scores}
        self.last_recordings = [
            {"episode": k, "seed": self.seed + k, "success": bool(successes[k]),
             "return": float(returns[k]), "length": int(lengths[k]),
             "rgb": np.stack(f["rgb"]), "wrench": np.stack(f["wrench"]),
             "action": np.stack(f["action"])} for k, f in sorted(frames.items())]
        return self._result(returns, successes, lengths, t0)

    def _result(self, returns, successes, lengths, t0) -> dict:
        return {
            "success_rate": float(np.mean(successes)),
            "mean_return": float(np.mean(returns)),
            "mean_length": float(np.mean(lengths)),
            "episodes": self.episodes,
            "eval_s": time.perf_counter() - t0,
        }

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _random_episodes(ev: Evaluator, task: str, env_overrides: dict, seed: int, episodes: int,
                     cache, progress, stop) -> dict:
    """The random policy on the evaluation's episodes: from `cache` when it holds them."""
    if not cache:
        return _step_random(ev, seed, progress, stop) | {"random_cached": False}
    k = baseline_cache.key(task, env_overrides, seed, episodes)
    with baseline_cache.computing(cache, k, stop) as held:  # a run beside may be stepping them
        hit = baseline_cache.load(cache, k)
        if hit is not None:
            return {name: hit[name] for name in RANDOM_KEYS} | {"random_cached": True}
        if not held:  # stopped while waiting for the other run
            raise EvaluationStopped("stopped while another run stepped the random episodes")
        out = _step_random(ev, seed, progress, stop)
        baseline_cache.save(cache, k, out)
    return out | {"random_cached": False}


def _step_random(ev: Evaluator, seed: int, progress, stop) -> dict:
    base = ev.evaluate_random(progress=progress, stop=stop)
    return {"random_success_rate": base["success_rate"], "random_return": base["mean_return"],
            "random_episode_records": episode_records(ev.last_episodes, seed)}


RANDOM_KEYS = ("random_success_rate", "random_return", "random_episode_records")


def evaluate_checkpoint(path, which: str | None = None, task: str | None = None,
                        episodes: int = 10, seed: int = 20_000, random: bool = False,
                        progress=None, env_sets: list[str] | None = None,
                        workers: int = DEFAULT_WORKERS, stop=None,
                        video_dir: str | Path | None = None, video_episodes: int = 2,
                        video_stem: str | None = None,
                        random_cache: str | Path | None = None) -> dict:
    """Evaluate a checkpoint (a file, or a run folder: `which` = "best", "latest" or None,
    best when present) over `episodes` deterministic episodes from reset seed `seed` on, in a
    fresh env of its task; with `random`, the uniform random policy on the same episodes too.
    The env gets the options the run recorded (the learner's `env_overrides`), then
    `env_sets` (`--env-set KEY=VALUE` strings) on top. `workers`: envs run in parallel, in
    worker processes (1: one env in this process; see `Evaluator`).

    `progress(label, done, episodes, successes)` is called after every episode (label
    "policy" or "random"); `stop` (an event) ends it with `EvaluationStopped`. Returns
    {"success_rate", "mean_return", "mean_length", "episodes", "eval_s", "episode_records"
    (`episode_records`), "task", "checkpoint", "which", "seed", "workers", "learner_step",
    "weights_version", "env_steps", "best_eval"} and, with `random`, "random_success_rate",
    "random_return", "random_episode_records". With `video_dir`, the first `video_episodes`
    episodes of the policy become `<video_dir>/<video_stem or task>-ep<k>.mp4` ("videos": their
    paths, "video_s": the seconds drawing and encoding them took). With `random_cache` (a
    folder), the random policy's episodes are read from there when the same task, env options,
    seeds and code ran them before (`vtt/learning/baseline_cache.py`; "random_cached" says
    which), and kept there otherwise.
    """
    file = resolve(path, which)
    state = load_checkpoint(file)
    agent_cfg = from_dict(state["config"])
    agent_cfg.device = "cpu"
    task = task or state.get("learner", {}).get("task")
    if not task:
        raise ValueError(f"checkpoint {file} names no task; pass one")
    env_overrides = {**state.get("learner", {}).get("env_overrides", {}),
                     **parse_env_sets(task, env_sets)}
    agent = SlacAgent(agent_cfg)
    agent.load_state_dict(state["agent"])

    def report(label):
        return None if progress is None else (lambda d, n, s: progress(label, d, n, s))

    record = video_episodes if video_dir is not None else 0
    ev = Evaluator(task, agent_cfg, episodes=episodes, seed=seed, env_overrides=env_overrides,
                   workers=workers, record=record)
    env_overrides = ev.env_overrides  # the task's evaluation options included
    try:
        result = ev.evaluate(agent.actor_weights(), progress=report("policy"), stop=stop)
        result["episode_records"] = episode_records(ev.last_episodes, seed)
        if record:
            from vtt.learning.video import save_episode_videos

            t0 = time.perf_counter()
            saved = save_episode_videos(ev.last_recordings, video_dir, video_stem or task,
                                        task)
            result["videos"] = [str(path) for path, _ in saved]
            result["video_s"] = round(time.perf_counter() - t0, 3)
        if random:
            result |= _random_episodes(ev, task, env_overrides, seed, episodes, random_cache,
                                       report("random"), stop)
    finally:
        ev.close()
    best = state.get("best")
    return result | {
        "task": task, "checkpoint": str(file), "env_overrides": env_overrides,
        "which": {BEST: "best", LATEST: "latest"}.get(file.name, "file"),
        "seed": int(seed), "workers": int(workers),
        "learner_step": int(state["counters"]["learner_step"]),
        "weights_version": int(state["counters"]["weights_version"]),
        "env_steps": int(state.get("env_steps", 0)),
        "best_eval": None if best is None else dict(best),
    }


def held_out_evaluation(folder, task: str, episodes: int, seed: int, workers: int = DEFAULT_WORKERS,
                        stop=None, out=sys.stderr, record: dict | None = None,
                        video_episodes: int = 2, random_cache: bool = True) -> dict | None:
    """The end of a timed run: its best checkpoint (best.pt; latest.pt if it has none) over
    `episodes` held-out episodes from reset seed `seed` on, beside the random policy on the
    same ones, with progress lines on `out`. Writes and returns `<folder>/final_eval.json`
    (`record`'s fields, e.g. the run's task and budget, with the figures); None when `stop`
    interrupts it. Its first `video_episodes` episodes become `<folder>/videos/final-ep<k>.mp4`.
    The random policy's episodes come from the user's cache (`baseline_cache.folder_for`)
    when an earlier run already stepped the same ones (`random_cache`; baseline_cache.py)."""
    folder = Path(folder)
    t0 = time.monotonic()
    print(f"final eval: the best checkpoint and the random policy over {episodes} episodes each "
          f"(seeds {seed}..{seed + episodes - 1})", file=out, flush=True)
    every = max(1, min(10, episodes // 10))

    def progress(label: str, done: int, total: int, successes: int) -> None:
        if done % every == 0 or done == total:
            print(f"[{time.monotonic() - t0:6.0f}s] final eval {label:6s} {done:>4d}/{total} "
                  f"episodes | success {successes / done:.2f}", file=out, flush=True)

    try:
        result = evaluate_checkpoint(folder, task=task, episodes=episodes, seed=seed,
                                     random=True, progress=progress, workers=workers, stop=stop,
                                     video_dir=folder / "videos" if video_episodes else None,
                                     video_episodes=video_episodes, video_stem="final",
                                     random_cache=(baseline_cache.folder_for(folder)
                                                   if random_cache else None))
    except EvaluationStopped:
        print("final eval interrupted: no final_eval.json", file=out, flush=True)
        return None
    final = {
        **(record or {}),
        "final_eval_success": result["success_rate"],
        "random_success": result["random_success_rate"],
        "final_eval_return": result["mean_return"],
        "random_return": result["random_return"],
        "random_cached": result["random_cached"],
        "final_eval_episodes": episodes, "final_eval_seed": seed,
        "final_eval_mean_length": result["mean_length"],
        "best_checkpoint": result["checkpoint"], "checkpoint_which": result["which"],
        "eval_env_overrides": result["env_overrides"],
        "best_eval": result["best_eval"],
        "checkpoint_env_steps": result["env_steps"],
        "final_eval_s": round(time.monotonic() - t0, 1),
        "run_dir": str(folder),
        "videos": result.get("videos", []),
        "episode_records": {"policy": result["episode_records"],
                            "random": result["random_episode_records"]},
    }
    write_json(folder / "final_eval.json", final)
    print(f"final eval: success {final['final_eval_success']:.2f} (random "
          f"{final['random_success']:.2f}{', cached' if final['random_cached'] else ''}), return {final['final_eval_return']:.2f} (random "
          f"{final['random_return']:.2f}) over {episodes} episodes in {final['final_eval_s']:.0f}s",
          file=out, flush=True)
    return final
