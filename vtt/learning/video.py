"""Evaluation videos: an episode's 84x84 frames upscaled beside a plot of its wrench, as mp4.

    frames = episode_frames(rec, title="reach ep 0: SUCCESS")  # (T+1, H, W, 3) uint8
    write_mp4("videos/eval-0001000-ep0.mp4", frames, fps=FPS)
    read_mp4("videos/eval-0001000-ep0.mp4")                     # the decoded frames back
    gif_bytes(frames)                                           # TensorBoard's video format

A recording (`Evaluator(record=K).last_recordings`) holds one episode: `rgb` uint8
(T+1, 3, 84, 84) and `wrench` float32 (T+1, 6), the agent's view after the reset and after
each of its T steps, with its `success`, `return`, `length` (T), `episode` index and `seed`.
A video has one frame per observation: T+1 frames for an episode of T steps.

The figure (title, axes, the wrench's curves over the whole episode) is drawn once per
episode with matplotlib; each frame pastes the upscaled image into it and marks the step on
the plot, so a frame costs a copy, not a drawing. mp4 is H.264 (yuv420p) through PyAV,
whose wheels carry ffmpeg's libraries; written to a temporary file and renamed.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

FPS = 10  # frames per second of the videos (an env step is ~0.1 s of the task's motion)
SCALE = 4  # the 84x84 view drawn at 336x336
PLOT_W = 400  # pixels of the wrench plot's panel
TITLE_H = 28  # pixels above the view for the title
CURSOR = np.array([220, 40, 40], dtype=np.uint8)  # the current step's mark on the plot


def episode_frames(rec: dict, title: str, scale: int = SCALE) -> np.ndarray:
    """The video frames (T+1, H, W, 3) uint8 of one recording: the view upscaled `scale`
    times on the left, the wrench plot with the current step marked on the right."""
    rgb = np.asarray(rec["rgb"])
    wrench = np.asarray(rec["wrench"], dtype=np.float32)
    if rgb.ndim != 4 or rgb.shape[1] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"a recording's rgb must be uint8 (T, 3, H, W), got {rgb.dtype} "
                         f"{rgb.shape}")
    if wrench.shape != (len(rgb), 6):
        raise ValueError(f"a recording's wrench must be ({len(rgb)}, 6), got {wrench.shape}")
    side_h, side_w = rgb.shape[2] * scale, rgb.shape[3] * scale
    base, cursor_x, plot_rows = _background(wrench, title, side_h, side_w)
    out = np.repeat(base[None], len(rgb), axis=0)
    view = rgb.transpose(0, 2, 3, 1).repeat(scale, axis=1).repeat(scale, axis=2)
    out[:, TITLE_H:TITLE_H + side_h, :side_w] = view
    for t, x in enumerate(cursor_x):
        for top, bottom in plot_rows:
            out[t, top:bottom, x] = CURSOR
    return out


def _background(wrench: np.ndarray, title: str, side_h: int, side_w: int):
    """The frame without the view: (H, W, 3) uint8, the pixel column of each step on the
    plots, and the (top, bottom) pixel rows of each plot."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h, w = TITLE_H + side_h, side_w + PLOT_W
    h, w = h + h % 2, w + w % 2  # H.264's yuv420p wants even sizes
    dpi = 100
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    fig.text(0.01, 1 - 0.5 * TITLE_H / h, title, fontsize=9, va="center", ha="left")
    steps = np.arange(len(wrench))
    left = (side_w + 62) / w
    width = (PLOT_W - 74) / w
    bottom_px, gap_px, top_px = 36, 26, 10
    plot_px = (side_h - bottom_px - gap_px - top_px) / 2
    plot_h = plot_px / h
    axes = []
    for row, (cols, label, names) in enumerate(((slice(0, 3), "force (N)", "xyz"),
                                                (slice(3, 6), "torque (Nm)", "xyz"))):
        bottom = (bottom_px + (1 - row) * (plot_px + gap_px)) / h
        ax = fig.add_axes((left, bottom, width, plot_h))
        for i, name in enumerate(names):
            ax.plot(steps, wrench[:, cols][:, i], lw=1, label=name)
        ax.set_xlim(0, max(1, len(wrench) - 1))
        ax.set_ylabel(label, fontsize=7)
        ax.tick_params(labelsize=6)
        if row == 0:
            ax.legend(fontsize=6, loc="upper right", ncol=3)
        else:
            ax.set_xlabel("step", fontsize=7)
        axes.append(ax)
    canvas.draw()
    base = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
    xs = [int(round(axes[0].transData.transform((t, 0))[0])) for t in steps]
    xs = [min(max(x, 0), w - 1) for x in xs]
    rows = []
    for ax in axes:  # display coordinates count from the bottom
        y0, y1 = ax.get_window_extent().y0, ax.get_window_extent().y1
        rows.append((int(h - y1) + 1, int(h - y0)))
    return base, xs, rows


def write_mp4(path: str | Path, frames: np.ndarray, fps: int = FPS) -> Path:
    """Encode frames (N, H, W, 3) uint8 (H, W even) as an H.264 mp4 at `path`, atomically."""
    import av

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or not len(frames):
        raise ValueError(f"frames must be uint8 (N, H, W, 3) with N >= 1, got {frames.dtype} "
                         f"{frames.shape}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with av.open(str(tmp), mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "23", "preset": "ultrafast"}
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    os.replace(tmp, path)
    return path


def read_mp4(path: str | Path) -> np.ndarray:
    """Every frame of a video file, decoded: (N, H, W, 3) uint8."""
    import av

    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


def gif_bytes(frames: np.ndarray, fps: int = FPS, shrink: int = 2) -> bytes:
    """An animated GIF of the frames, `shrink` times smaller: how TensorBoard shows a video
    (its images tab plays it)."""
    from PIL import Image

    small = np.asarray(frames)[:, ::shrink, ::shrink]
    images = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.FASTOCTREE)
              for f in small]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:],
                   duration=int(1000 / fps), loop=0)
    return buf.getvalue()


def episode_title(task: str, rec: dict, label: str = "") -> str:
    """'<task> <label> episode k (seed s): SUCCESS|FAILURE, return r, T steps'."""
    outcome = "SUCCESS" if rec["success"] else "FAILURE"
    head = f"{task} {label} " if label else f"{task} "
    return (f"{head}episode {rec['episode']} (seed {rec['seed']}): {outcome}, "
            f"return {rec['return']:.2f}, {rec['length']} steps")


def save_episode_videos(recordings: list[dict], folder: str | Path, stem: str, task: str,
                        label: str = "") -> list[tuple[Path, np.ndarray]]:
    """One mp4 per recording, `<folder>/<stem>-ep<k>.mp4`; (path, frames) of each."""
    out = []
    for rec in recordings:
        frames = episode_frames(rec, episode_title(task, rec, label))
        path = write_mp4(Path(folder) / f"{stem}-ep{rec['episode']}.mp4", frames)
        out.append((path, frames))
    return out
