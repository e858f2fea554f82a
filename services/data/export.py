"""`vtt dataset export`'s work: the whole episodes of a demonstration set or of a run's replay
log, written as a dataset in a standard format (LeRobot v2.1: `services/data/lerobot.py`).

    summary = export(src, out, fmt="lerobot")   # src: a demo set, a run folder or its replay/

A demonstration set (`services/data/demos.py`) gives every episode with its recorded success. A
replay log (`<run>/replay`, the segment log of StepChunks the replay service persists) is
read without writing to it, so a running replay may be exported: its episodes whose first
chunk the disk bound has deleted are skipped and counted, an episode still under way is
exported as far as it goes (not done), and success is not recorded there (null).
"""

from __future__ import annotations

import time
from pathlib import Path

from proto.errors import ProtocolError
from proto.limits import DEFAULT_LIMITS
from proto.messages import StepChunk
from services.data import episodes as eps
from services.data.demos import CHUNKS, MANIFEST, DemoError, read_demos
from vtt.replay.persist import is_segment_log, read_records

FORMATS = ("lerobot",)
DEFAULT_FPS = 20  # the sim envs' render_fps: an action is a reached displacement, no fixed rate


def source_episodes(src, task: str | None = None) -> tuple[str, list[eps.Episode], dict]:
    """(task, whole episodes in order, what was read) of a demo set or a replay log."""
    src = Path(src)
    if (src / MANIFEST).is_file() or (src / CHUNKS).is_dir():
        manifest, chunks = read_demos(src)
        episodes, skipped = eps.assemble(chunks)
        for ep in episodes:
            ep.success = bool(manifest["episodes"][ep.source["episode_id"]]["success"])
        what = {"kind": "demos", "chunks": len(chunks), "undecodable": 0}
    else:
        log = src / "replay" if is_segment_log(src / "replay") else src
        if not is_segment_log(log):
            raise DemoError(f"{src}: neither a demonstration set (manifest.json) nor a replay "
                            f"log (seg-*.log files, or a run folder with replay/)")
        chunks, bad = [], 0
        for record in read_records(log):
            try:
                chunks.append(StepChunk.decode(record, DEFAULT_LIMITS))
            except ProtocolError:
                bad += 1
        episodes, skipped = eps.assemble(chunks)
        what = {"kind": "replay", "chunks": len(chunks), "undecodable": bad}
    tasks = sorted({ep.task for ep in episodes})
    if task is None:
        if len(tasks) > 1:
            raise DemoError(f"{src} holds episodes of tasks {tasks}; choose one with --task")
        task = tasks[0] if tasks else None
    episodes = [ep for ep in episodes if ep.task == task]
    if not episodes:
        raise DemoError(f"{src}: no whole episode{' of task ' + task if task else ''} to export")
    what |= {"skipped": skipped, "unfinished": sum(not ep.ended for ep in episodes)}
    return task, episodes, what


def task_fps(task: str) -> int:
    """The env's declared frame rate (its render_fps), DEFAULT_FPS for an unknown task."""
    from vtt.envs import TASKS, env_class

    return int(env_class(task).metadata.get("render_fps", DEFAULT_FPS)) if task in TASKS \
        else DEFAULT_FPS


def export(src, out, fmt: str = "lerobot", task: str | None = None,
           fps: int | None = None) -> dict:
    """Write the episodes of `src` to the new folder `out`; returns what was written."""
    from services.data import lerobot as lerobot_format

    if fmt not in FORMATS:
        raise DemoError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}")
    t0 = time.perf_counter()
    task, episodes, what = source_episodes(src, task)
    fps = int(fps or task_fps(task))
    info = lerobot_format.write_dataset(episodes, out, task, fps)
    return {"format": fmt, "src": str(src), "out": str(out), "task": task, "fps": fps,
            "episodes": info["total_episodes"], "frames": info["total_frames"],
            "steps": sum(ep.steps for ep in episodes), **what,
            "seconds": round(time.perf_counter() - t0, 3)}
