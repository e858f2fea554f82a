"""TensorBoard event files in a run folder, for `tensorboard --logdir`, and what a
periodic evaluation leaves besides its row of eval.csv (`EvalMedia`).

    events = RunEvents(run_dir)          # <run_dir>/events.out.tfevents.*
    events.train_row(means, counters)    # a train.csv row: its loss means, speed, replay size
    events.evaluation(result, env_steps) # eval/success_rate, eval/mean_return, ...
    events.image("eval/reconstruction", hwc, env_steps)
    events.video("eval/video/ep0", frames, env_steps)
    events.close()

Every point's step is the run's env steps (the x axis of train.png and eval.png, and what
the arms of `vtt experiment` are compared at); pre-training's rows all sit at the initial
collection's env steps. Tags: the loss terms under their train.csv names (`model/total`,
`model/kld`, ..., `sac/critic`, `sac/alpha`, `sac/entropy`, `alignment/align`, ...),
`speed/iterations_per_s` and `speed/updates_per_s` (between two rows), `replay/steps`
(resident in the replay, when the replay says) and `replay/env_steps` (inserted over the run),
`eval/*` (`evaluation`), `eval/reconstruction` (an image) and `eval/video/ep<k>` (an animated
GIF, TensorBoard's video; the mp4s are in the run folder's videos/).

Writing is cheap for the caller: torch's `SummaryWriter` queues each event and a thread of
its own writes the file; a resumed run adds a new events file to the same folder, which
TensorBoard reads as the same run.

`EvalMedia`: the videos of an evaluation's first episodes, a reconstruction image and the
evaluation's TensorBoard events.

    media = EvalMedia(run_dir, "reach", events, video_episodes=2)
    Evaluator(..., record=media.record)           # the episodes it needs recorded
    timing = media.write(result, evaluator.last_recordings, agent, env_steps)

`write` draws and encodes `<run_dir>/videos/eval-<env steps>-ep<k>.mp4` for the first
`video_episodes` recordings (`vtt.learning.video`), and with `events` (a `RunEvents`)
writes the evaluation's scalars, each video as an animated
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

EVAL_SCALARS = ("success_rate", "mean_return", "mean_length", "eval_s")


class RunEvents:
    def __init__(self, run_dir: str | Path, flush_secs: int = 30):
        from torch.utils.tensorboard import SummaryWriter

        self.run_dir = Path(run_dir)
        self.writer = SummaryWriter(log_dir=str(self.run_dir), flush_secs=flush_secs)
        self._last: tuple[float, int, int] | None = None  # wall_s, iterations, learner_step

    def scalars(self, values: dict[str, float], step: int) -> None:
        for tag, value in values.items():
            if value is not None:
                self.writer.add_scalar(tag, float(value), int(step))

    def train_row(self, means: dict[str, float], counters: dict) -> None:
        """One train.csv row: its loss means, the iterations and updates per second since the
        last row, the replay's size."""
        step = int(counters["env_steps"])
        values = dict(means)
        now = (float(counters["wall_s"]), int(counters["iterations"]),
               int(counters["learner_step"]))
        if self._last is not None and now[0] > self._last[0]:
            dt = now[0] - self._last[0]
            values["speed/iterations_per_s"] = (now[1] - self._last[1]) / dt
            values["speed/updates_per_s"] = (now[2] - self._last[2]) / dt
        self._last = now
        values["replay/env_steps"] = step
        if counters.get("replay_steps") is not None:
            values["replay/steps"] = counters["replay_steps"]
        self.scalars(values, step)

    def evaluation(self, result: dict, step: int, prefix: str = "eval") -> None:
        self.scalars({f"{prefix}/{k}": result[k] for k in EVAL_SCALARS if k in result}, step)

    def image(self, tag: str, hwc: np.ndarray, step: int) -> None:
        """An (H, W, 3) uint8 image."""
        self.writer.add_image(tag, np.asarray(hwc), int(step), dataformats="HWC")

    def video(self, tag: str, frames: np.ndarray, step: int) -> None:
        """Frames (N, H, W, 3) uint8 as an animated GIF: TensorBoard's images tab plays it."""
        from tensorboard.compat.proto.summary_pb2 import Summary

        from vtt.learning.video import gif_bytes

        frames = np.asarray(frames)
        data = gif_bytes(frames)
        h, w = frames[0, ::2, ::2].shape[:2]
        image = Summary.Image(height=h, width=w, colorspace=3, encoded_image_string=data)
        summary = Summary(value=[Summary.Value(tag=tag, image=image)])
        self.writer._get_file_writer().add_summary(summary, int(step), time.time())

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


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
