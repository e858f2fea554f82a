"""TensorBoard event files in a run folder: what the learner logs, for `tensorboard --logdir`.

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
