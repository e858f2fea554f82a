"""Whether a stopped `vtt up` run may be resumed in its folder: its up.json, its supervisor no
longer running, and only the launch's resources changed (`RESUME_FREE`)."""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

from services.errors import UserError
from services.run_spec import UpConfig

# UpConfig fields a resumed run may change: the launch's resources and timings, not the run.
RESUME_FREE = frozenset({
    "actors", "num_envs", "minutes", "run_root", "run_dir", "resume", "threads",
    "progress_every_s", "stop_timeout_s", "ready_timeout_s", "router_port", "tensorboard",
    "video_episodes"})


def _alive_supervisor(pid: object) -> bool:
    """Whether `pid` is a running `vtt up` (up.json's writer) other than this process."""
    if not isinstance(pid, int) or pid == os.getpid():
        return False
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"up" in cmdline and any(b"vtt" in part or b"services.cli" in part
                                    for part in cmdline)


def previous_launch(folder: Path, cfg: UpConfig) -> dict:
    """up.json of the run `cfg.resume` continues; UserError when there is none, it is still
    running, or it was started with other values of the fields outside RESUME_FREE."""
    path = folder / "up.json"
    if not path.exists():
        raise UserError(f"--resume: {folder} holds no vtt up run (no up.json)")
    try:
        launch = json.loads(path.read_text())
        saved = launch["config"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"--resume: cannot read {path}: {exc}") from exc
    finished = "summary" in launch and not launch["summary"].get("running", False)
    if _alive_supervisor(launch.get("pid")) and not finished:
        raise UserError(f"--resume: the run in {folder} is still running (vtt up pid "
                        f"{launch['pid']}): stop it first")
    now = json.loads(json.dumps(asdict(cfg)))  # tuples as lists, as up.json holds them
    diffs = [f"{k}={saved[k]!r} (now {v!r})" for k, v in now.items()
             if k not in RESUME_FREE and k in saved and saved[k] != v]
    if diffs:
        raise UserError(f"--resume: {folder} was started with " + ", ".join(diffs)
                        + "; repeat the run's own flags (e.g. --config "
                        f"{folder / 'command.toml'}); only --actors, --num-envs, --minutes, "
                        "--threads, the timings, --router-port, --tensorboard and "
                        "--video-episodes may change")
    return launch
