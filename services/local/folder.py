"""The run folder of `vtt local`: which one a run writes to, and whether it may resume there.

    folder = choose_folder(cfg, agent_cfg)     # cfg: a services.run_spec.LocalConfig

`--run-dir` names it, `--resume` without one takes the newest `runs/<task>-<fusion>-*`, and
otherwise a new `runs/<task>-<fusion>-<timestamp>/` is made (`services.builder.run_dir`). A
folder that already holds a run is refused without `--resume`; with it, `check_resumable`
refuses a config that differs from the folder's saved one in anything but the budget and this
process's resources (`RESUME_FREE`), naming the fields.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from services.builder import latest_run_dir, run_dir
from services.errors import UserError
from vtt.config import to_dict


class RunFolderError(UserError):
    """The run folder does not fit the command: nothing to resume, another run's, or taken."""


# LocalConfig fields a resumed run may change: its budget and this process's resources.
RESUME_FREE = frozenset({
    "env_steps", "minutes", "max_updates", "final_eval_episodes", "final_eval_seed",
    "replay_capacity", "run_root", "run_dir", "resume", "metrics_port", "threads", "device",
    "progress_every_s", "eval_workers", "env_workers", "checkpoint_every", "tensorboard",
    "video_episodes"})


# the agent's fields that are the host's, not the run's: where it computes and in which
# precision ("auto" resolves per host), so a run resumes on another machine
AGENT_RESOURCES = frozenset({"device", "bf16"})


def _plain(value):
    """A config value as JSON reads it back (tuples become lists)."""
    return json.loads(json.dumps(value))


def check_resumable(cfg, agent_cfg, folder: Path) -> None:
    """Refuse (RunFolderError naming the fields) to resume `folder` with a config that is not
    its run's: only the budget and the process's resources (RESUME_FREE) may change."""
    saved_path = folder / "config.json"
    if not saved_path.exists():
        raise RunFolderError(f"--resume: {folder} holds no run (no config.json)")
    try:
        saved = json.loads(saved_path.read_text())
    except (OSError, ValueError) as exc:
        raise RunFolderError(f"--resume: cannot read {saved_path}: {exc}") from exc
    if not isinstance(saved, dict) or "local" not in saved or "agent" not in saved:
        role = next((r for r in ("learner", "replay", "actor") if isinstance(saved, dict)
                     and r in saved), None)
        raise RunFolderError(f"--resume: {folder} holds "
                             + (f"a vtt {role} run" if role else "another config.json")
                             + ", not a vtt local one")
    now = _plain({"local": asdict(cfg), "agent": to_dict(agent_cfg)})
    diffs = [f"{k}={saved['local'][k]!r} (now {v!r})" for k, v in now["local"].items()
             if k not in RESUME_FREE and k in saved["local"] and saved["local"][k] != v]

    def walk(old: dict, new: dict, where: str) -> None:
        for k, v in new.items():
            if k not in old or where + k in AGENT_RESOURCES:
                continue
            if isinstance(v, dict) and isinstance(old[k], dict):
                walk(old[k], v, f"{where}{k}.")
            elif old[k] != v:
                diffs.append(f"agent {where}{k}={old[k]!r} (now {v!r})")

    walk(saved["agent"], now["agent"], "")
    if diffs:
        raise RunFolderError(f"--resume: {folder} was started with " + ", ".join(diffs)
                         + "; repeat the run's own flags (only the budget, --checkpoint-every, "
                           "--threads, --device, bf16, --metrics-port and the workers may change)")


def holds_run(folder: Path) -> bool:
    return (folder / "checkpoints" / "latest.pt").exists() or any(
        (folder / "replay").glob("seg-*.log"))


def choose_folder(cfg, agent_cfg) -> Path:
    """The folder `cfg` (a LocalConfig) runs in; RunFolderError where it may not."""
    if cfg.run_dir:
        folder = Path(cfg.run_dir)
    elif cfg.resume:
        folder = latest_run_dir(cfg.task, cfg.fusion, cfg.run_root)
        if folder is None:
            raise RunFolderError(
                f"--resume: no run {cfg.task}-{cfg.fusion}-* under {cfg.run_root}")
    else:
        folder = run_dir(cfg.task, cfg.fusion, cfg.run_root)
    if cfg.resume:
        check_resumable(cfg, agent_cfg, folder)
    elif holds_run(folder):
        raise RunFolderError(f"{folder} already holds a run: pass --resume to continue it, or "
                             "choose another --run-dir")
    return folder
