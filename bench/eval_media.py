"""`vtt bench eval-media`: what the evaluation videos and TensorBoard events cost per evaluation.

Runs a periodic evaluation of a fresh agent of `--preset` on `--task` (`--episodes` episodes,
`--eval-workers` envs) twice: without recording and recording its first `--video-episodes`;
then times `EvalMedia.write` (drawing and encoding the mp4s; the events: scalars, the GIFs and
the reconstruction image) into a temporary run folder, `--repeats` times, and prints the
medians; and what one train.csv row's events (15 scalars) cost the learner's thread. The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics

COMMAND = ("bench", "eval-media")
HELP = "time the evaluation videos and TensorBoard events of one evaluation"
ROWS = 200
TRAIN_TAGS = ("model/total", "model/kld", "model/image", "model/reward", "model/contact",
              "model/align", "sac/critic", "sac/q", "sac/actor", "sac/alpha", "sac/entropy",
              "alignment/align")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="reach")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--episodes", type=int, default=5, help="episodes per evaluation")
    p.add_argument("--video-episodes", type=int, default=2, help="K: episodes recorded")
    p.add_argument("--eval-workers", type=int, default=2)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")


def run(args: argparse.Namespace) -> int:
    import tempfile
    import time

    import torch

    from services.builder import agent_config
    from vtt.agent import SlacAgent
    from vtt.learning.evaluation import Evaluator
    from vtt.learning.events import EvalMedia, RunEvents

    if min(args.episodes, args.video_episodes, args.repeats, args.eval_workers) < 1:
        raise ValueError("--episodes, --video-episodes, --repeats and --eval-workers must be >= 1")
    torch.set_num_threads(args.threads)
    cfg = agent_config(args.preset, "vtt", args.task)
    agent = SlacAgent(cfg)
    weights = agent.actor_weights()
    times: dict[str, list[float]] = {"eval_s": [], "eval_recording_s": [], "video_s": [],
                                     "events_s": []}
    lengths = []
    with tempfile.TemporaryDirectory() as tmp:
        events = RunEvents(tmp)
        media = EvalMedia(tmp, args.task, events, args.video_episodes)
        plain = Evaluator(args.task, cfg, args.episodes, workers=args.eval_workers)
        recording = Evaluator(args.task, cfg, args.episodes, workers=args.eval_workers,
                              record=media.record)
        try:
            for i in range(args.repeats):
                t0 = time.perf_counter()
                plain.evaluate(weights)
                times["eval_s"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                result = recording.evaluate(weights)
                times["eval_recording_s"].append(time.perf_counter() - t0)
                recs = recording.last_recordings
                lengths = [r["length"] for r in recs]
                timing = media.write(result, recs, agent, env_steps=1000 * (i + 1))
                times["video_s"].append(timing["video_s"])
                times["events_s"].append(timing["events_s"])
            means = {k: 0.5 for k in TRAIN_TAGS}
            t0 = time.perf_counter()
            for i in range(ROWS):
                events.train_row(means, {"env_steps": i, "wall_s": float(i),
                                         "iterations": i, "learner_step": 3 * i,
                                         "replay_steps": i})
            row_ms = (time.perf_counter() - t0) / ROWS * 1000
            events.close()
        finally:
            plain.close()
            recording.close()
    med = {k: round(statistics.median(v), 3) for k, v in times.items()}
    med["recording_s"] = round(med["eval_recording_s"] - med["eval_s"], 3)
    med["media_s"] = round(med["recording_s"] + med["video_s"] + med["events_s"], 3)
    med["train_row_events_ms"] = round(row_ms, 3)
    out = {"task": args.task, "preset": args.preset, "episodes": args.episodes,
           "video_episodes": args.video_episodes, "episode_lengths": lengths,
           "eval_workers": args.eval_workers, "repeats": args.repeats, **med}
    print(f"one evaluation of {args.episodes} episodes: {med['eval_s']:.2f}s; recording "
          f"{args.video_episodes} of them +{med['recording_s']:.2f}s, their mp4s "
          f"{med['video_s']:.2f}s, the events (scalars, GIFs, reconstruction) "
          f"{med['events_s']:.2f}s: +{med['media_s']:.2f}s per evaluation; a train row's "
          f"events {row_ms:.2f} ms")
    print(json.dumps(out), flush=True)
    return 0
