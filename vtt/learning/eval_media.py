"""What a periodic evaluation leaves besides its row of eval.csv: the videos of its first
episodes, a reconstruction image and its TensorBoard events.

    media = EvalMedia(run_dir, "reach", events, video_episodes=2)
    Evaluator(..., record=media.record)           # the episodes it needs recorded
    timing = media.write(result, evaluator.last_recordings, agent, env_steps)

`write` draws and encodes `<run_dir>/videos/eval-<env steps>-ep<k>.mp4` for the first
`video_episodes` recordings (`vtt.learning.video`), and with `events` (a
`vtt.learning.events.RunEvents`) writes the evaluation's scalars, each video as an animated
GIF and `eval/reconstruction`: S+1 frames from the middle of the first recorded episode
(top) and the latent model's posterior decoding of them (bottom), twice their size. It runs
in the learner's thread when the evaluation's answer comes in from its worker (the
reconstruction is the latent model of that moment, a few iterations past the evaluated
weights), and returns what it cost: {"video_s", "events_s"} (also logged as `eval/video_s`,
`eval/events_s`).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


class EvalMedia:
    def __init__(self, run_dir: str | Path, task: str, events=None, video_episodes: int = 2):
        if video_episodes < 0:
            raise ValueError(f"video episodes must be >= 0, got {video_episodes}")
        self.video_dir = Path(run_dir) / "videos"
        self.task = task
        self.events = events
        self.video_episodes = video_episodes

    @property
    def record(self) -> int:
        """Episodes the evaluation must record: the videos', or one for the reconstruction."""
        return max(self.video_episodes, 1 if self.events is not None else 0)

    def write(self, result: dict, recordings: list[dict], agent, env_steps: int) -> dict:
        from vtt.learning.video import episode_frames, episode_title, write_mp4

        step = int(env_steps)
        t0 = time.perf_counter()
        videos = []
        for rec in recordings[:self.video_episodes]:
            frames = episode_frames(rec, episode_title(self.task, rec, f"at {step} env steps"))
            write_mp4(self.video_dir / f"eval-{step:08d}-ep{rec['episode']}.mp4", frames)
            videos.append((rec["episode"], frames))
        t1 = time.perf_counter()
        if self.events is not None:
            self.events.evaluation(result, step)
            for k, frames in videos:
                self.events.video(f"eval/video/ep{k}", frames, step)
            if recordings:
                image = reconstruction_image(agent, recordings[0])
                if image is not None:
                    self.events.image("eval/reconstruction", image, step)
        timing = {"video_s": t1 - t0, "events_s": time.perf_counter() - t1}
        if self.events is not None:
            self.events.scalars({f"eval/{k}": v for k, v in timing.items()}, step)
        return timing


def reconstruction_image(agent, rec: dict, scale: int = 2) -> np.ndarray | None:
    """(2*84*scale, (S+1)*84*scale, 3) uint8: a window of S+1 frames from the middle of the
    recorded episode over their decoding by the agent's latent model; None for an episode
    shorter than a window. A generator of its own: the agent's training draws stay as they
    were."""
    import torch

    n = agent.cfg.seq_len + 1
    rgb, wrench, action = rec["rgb"], rec["wrench"], rec["action"]
    if len(rgb) < n:
        return None
    start = (len(rgb) - n) // 2
    window = slice(start, start + n)
    gen = torch.Generator(device=agent.device).manual_seed(0)
    images, _ = agent.reconstruct(rgb[None, window], wrench[None, window].astype(np.float32),
                                  action[None, start:start + n - 1].astype(np.float32), gen)
    decoded = (images[0] * 255.0 + 0.5).astype(np.uint8)
    rows = [np.concatenate(list(frames.transpose(0, 2, 3, 1)), axis=1)
            for frames in (rgb[window], decoded)]
    grid = np.concatenate(rows, axis=0)
    return grid.repeat(scale, axis=0).repeat(scale, axis=1)
