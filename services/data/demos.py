"""Demonstration sets: episodes recorded through the actors' env loop and chunker, on disk.

    manifest = record_demos("pushing", episodes=20, out="demos/pushing20")  # scripted
    manifest, chunks = read_demos("demos/pushing20")    # DemoError names what does not fit
    for chunk in chunks: ...                            # proto.messages.StepChunk, in order

A set is a folder:

* `chunks/`: a `vtt.replay.SegmentLog` (the replay service's own persistence format) whose
  records are encoded `StepChunk` messages, exactly what an actor publishes: each episode's
  steps cut by `vtt.acting.chunker.EpisodeChunker` into chunks of `chunk_steps`, the first
  carrying the reset observation; `actor_id` "demo", `episode_id` k (0-based, the set's
  episode index), `chunk_seq` increasing over the set, `policy_version` 0.
* `manifest.json`: `format` ("vtt-demos/1"), `task`, `source` ({"env": "sim"}, or "robot"
  with its config file), `env_overrides` (the `--env-set` options), `policy` ("scripted": the task's `expert_action()`, or "random"), `seed` (episode
  k is reset with seed + k), `action_dim`, `image_shape`, `chunk_steps`, `episodes` (one
  record each: index, reset seed, success, return, length, chunks, how it ended),
  `success_rate`,
  `steps`, `chunks`.

`--demos` also takes a LeRobot dataset (a folder with `meta/info.json`):
`read_manifest` and `read_demos` then read it through `services/data/lerobot_read.py`, which
`vtt dataset export` writes (docs/OPERATIONS.md "Bring your own data").

The manifest is written last (atomically): a folder without one is an interrupted recording
and is refused when read. Recording steps in-process envs (the scripted controllers read the
simulator's state, which a worker process does not expose) or the robot env
(`vtt actor --env robot --record DIR`: its scripted pusher, or random actions).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from proto.limits import DEFAULT_LIMITS
from proto.messages import StepChunk
from services.data.episodes import chunk_message
from services.errors import DemoError
from vtt.acting.chunker import EpisodeChunker
from vtt.env_loop import EnvLoop
from vtt.learning.checkpoint import write_json
from vtt.replay import SegmentLog

FORMAT = "vtt-demos/1"
MANIFEST = "manifest.json"
CHUNKS = "chunks"
DEMO_ACTOR = "demo"
DEMO_RUN = "demos"
POLICIES = ("scripted", "random")
LEROBOT_INFO = "meta/info.json"  # a LeRobot dataset instead of a recorded set



def record_demos(task: str, episodes: int, out, policy: str = "scripted", seed: int = 0,
                 env_overrides: dict | None = None, chunk_steps: int = 16,
                 progress=sys.stderr) -> dict:
    """Record `episodes` episodes of the sim task `task` into the folder `out` (see the
    module docstring); returns the manifest. `out` must not hold a set already."""
    from vtt import envs

    _check_new(out, policy, episodes)
    overrides = dict(env_overrides or {})
    env = envs.make(task, **overrides)
    try:
        return record_episodes(env, task, episodes, out, policy, seed, overrides, chunk_steps,
                               progress, source={"env": "sim"})
    finally:
        env.close()


def _check_new(out, policy: str, episodes: int) -> None:
    if policy not in POLICIES:
        raise DemoError(f"unknown demo policy {policy!r}; choose from {', '.join(POLICIES)}")
    if episodes < 1:
        raise DemoError(f"episodes must be >= 1, got {episodes}")
    out = Path(out)
    if (out / MANIFEST).exists() or (out / CHUNKS).exists():
        raise DemoError(f"{out} already holds a demonstration set; choose another folder")


def record_episodes(env, task: str, episodes: int, out, policy: str = "scripted",
                    seed: int = 0, env_overrides: dict | None = None, chunk_steps: int = 16,
                    progress=sys.stderr, source: dict | None = None, stop=None) -> dict:
    """Record `episodes` episodes of `env` (a sim env, or the robot env: anything with the
    env API and, for the scripted policy, `expert_action()`) into `out`; the caller closes
    the env. `source` goes into the manifest (where the episodes came from). A set `stop`
    event ends the recording after the episode under way, with the episodes so far."""
    _check_new(out, policy, episodes)
    if policy == "scripted" and not hasattr(env, "expert_action"):
        raise DemoError(f"the {task} env has no scripted controller (expert_action)")
    out = Path(out)
    log = SegmentLog(out / CHUNKS)
    records, seq, steps, t0 = [], 0, 0, time.monotonic()
    shape = env.action_space.shape
    try:
        loop = EnvLoop([env], env.max_episode_steps)
        chunker = EpisodeChunker(chunk_steps)
        for k in range(episodes):
            if stop is not None and stop.is_set():
                break
            obs, info = loop.reset(0, seed=seed + k)
            chunker.reset(k, obs, info.get("contact", False))
            rng = np.random.default_rng(seed + k)
            chunks, ended = 0, None
            while ended is None:
                if policy == "scripted":
                    action = np.asarray(env.expert_action(), dtype=np.float32)
                else:
                    action = rng.uniform(-1.0, 1.0, shape).astype(np.float32)
                (t,) = loop.step([action])
                # an episode cut by the loop's max_steps is a truncation, as the actor's
                truncated = t.truncated or (t.ended and not t.terminated)
                chunk = chunker.add(t.action, t.reward, t.terminated, truncated, t.obs,
                                    t.info.get("contact", False))
                if chunk is not None:
                    log.append(chunk_message(chunk, seq, task, DEMO_RUN, DEMO_ACTOR).encode(),
                               sync=False)
                    seq, chunks = seq + 1, chunks + 1
                if t.ended:
                    ended = t
            steps += ended.episode_steps
            records.append({"episode": k, "seed": seed + k, "success": bool(ended.success),
                            "return": round(float(ended.episode_return), 4),
                            "length": int(ended.episode_steps), "chunks": chunks,
                            "end": _end_reason(ended)})
            if progress is not None:
                won = sum(r["success"] for r in records)
                print(f"[{time.monotonic() - t0:6.0f}s] demos {task}: {k + 1}/{episodes} "
                      f"episodes | success {won / (k + 1):.2f} | steps {steps}", file=progress,
                      flush=True)
        log.flush(sync=True)
    finally:
        log.close()
    if not records:
        raise DemoError(f"stopped before the first episode: nothing recorded in {out}")
    manifest = {
        "format": FORMAT, "task": task, "source": dict(source or {}),
        "env_overrides": dict(env_overrides or {}), "policy": policy, "seed": int(seed),
        "action_dim": int(shape[0]), "image_shape": list(DEFAULT_LIMITS.image_shape),
        "chunk_steps": int(chunk_steps), "episodes": records,
        "success_rate": sum(r["success"] for r in records) / len(records),
        "steps": steps, "chunks": seq,
    }
    write_json(out / MANIFEST, manifest)
    return manifest


def _end_reason(t) -> str:
    """How an episode ended: success, terminated (another end, e.g. a safety stop on the
    robot: its info's `safety_stop`), or truncated."""
    if t.success:
        return "success"
    if t.terminated:
        return str(t.info.get("safety_stop") or "terminated")
    return "truncated"


def read_manifest(folder) -> dict:
    """The set's manifest; DemoError when the folder holds no finished set. A LeRobot
    dataset (meta/info.json) gives the manifest of its metadata (`services/data/lerobot_read.py`)."""
    folder = Path(folder)
    if (folder / LEROBOT_INFO).is_file():
        from services.data import lerobot_read

        return lerobot_read.read_manifest(folder)
    path = folder / MANIFEST
    if not path.is_file():
        what = ("an unfinished recording (no manifest.json)" if (folder / CHUNKS).exists()
                else "no demonstration set")
        raise DemoError(f"--demos {folder}: {what}")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DemoError(f"--demos {folder}: cannot read {path}: {exc}") from exc
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise DemoError(f"--demos {folder}: {path} is not a {FORMAT} manifest")
    return manifest


def check_fits(manifest: dict, folder, task: str, action_dim: int,
               image_shape: tuple[int, ...]) -> None:
    """DemoError (one line) when the set was recorded for another task, action size or
    image contract than the run's."""
    got = (manifest["task"], int(manifest["action_dim"]), tuple(manifest["image_shape"]))
    want = (task, int(action_dim), tuple(image_shape))
    for name, g, w in zip(("task", "action size", "image shape"), got, want, strict=True):
        if g != w:
            raise DemoError(f"--demos {folder}: recorded for {name} {g!r}, this run has {w!r}")


def read_demos(folder, limits=DEFAULT_LIMITS) -> tuple[dict, list[StepChunk]]:
    """The manifest and every chunk of the set, in recording order; DemoError when the
    chunks on disk are not the ones the manifest counts. A LeRobot dataset's episodes are cut
    into chunks here and pass the same decoder (dtype, shape, finite values, limits)."""
    folder = Path(folder)
    if (folder / LEROBOT_INFO).is_file():
        from proto.errors import ProtocolError
        from services.data import lerobot_read

        manifest, made = lerobot_read.read_dataset(folder, run=DEMO_RUN)
        try:
            return manifest, [StepChunk.decode(c.encode(), limits, run=DEMO_RUN) for c in made]
        except ProtocolError as exc:
            raise DemoError(f"--demos {folder}: {exc}") from exc
    manifest = read_manifest(folder)
    log = SegmentLog(folder / CHUNKS)
    try:
        chunks = [StepChunk.decode(record, limits, run=DEMO_RUN) for record in log.records()]
    finally:
        log.close()
    if len(chunks) != manifest["chunks"]:
        raise DemoError(f"--demos {folder}: {len(chunks)} chunks on disk, the manifest counts "
                        f"{manifest['chunks']}")
    return manifest, chunks


def report_recording(manifest: dict, out, json_line: bool, file=sys.stderr) -> dict:
    """What `vtt demos record` and `vtt actor --record` print of a finished recording: a line
    on `file`, and with `json_line` the summary as one JSON line on stdout; returns it."""
    summary = {k: manifest[k] for k in ("task", "source", "policy", "seed", "success_rate",
                                        "steps", "chunks")}
    summary |= {"episodes": len(manifest["episodes"]), "out": str(out)}
    print(f"recorded {summary['episodes']} {summary['task']} episodes ({summary['policy']}, "
          f"{summary['source'].get('env', '?')}, success {summary['success_rate']:.2f}, "
          f"{summary['steps']} steps) in {out}", file=file, flush=True)
    if json_line:
        print(json.dumps(summary), flush=True)
    return summary


def demo_summary(folder, manifest: dict) -> dict:
    """What a run's config and summary record of the set it learned from."""
    return {"path": str(Path(folder).resolve()), "task": manifest["task"],
            "policy": manifest["policy"], "episodes": len(manifest["episodes"]),
            "steps": manifest["steps"], "success_rate": manifest["success_rate"]}
