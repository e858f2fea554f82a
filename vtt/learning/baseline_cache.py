"""The random policy's held-out episodes, kept between runs: they depend only on the task,
the env options, the episodes' reset seeds and the code that steps them, not on the run, its
seed or its fusion (the random actions are drawn from each episode's own seed), so every run
of a task after the first reuses them instead of stepping them again (about half of a final
evaluation: door's 100 + 100 held-out episodes took 575 s on one core, docs/RESULTS.md).

The key hashes those inputs with the source of the envs, the env loop and the evaluation, and
the pybullet and numpy versions: any change to them misses the cache. Entries are JSON files
in a folder, `folder_for(run_folder)`: `$VTT_CACHE_DIR/random-baseline/` when that is set, else
the user's cache (`$XDG_CACHE_HOME` or `~/.cache`, then `vtt/random-baseline/`), shared by every
run of the user whatever folder it writes to; `.random-baseline/` beside the run folder only
where the user's cache cannot be written. `computing(folder, k, stop)` holds a lock
file per key while a run steps the episodes, so that a second run reaching its final
evaluation at the same moment waits for the first one's entry instead of stepping the same
episodes beside it.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import time
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import vtt

CACHE_FORMAT = "vtt-random-baseline/1"
_CODE = ("envs", "env_loop.py", "faults.py", "learning/evaluation.py")


@lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 over the files that decide what the random policy's episodes are."""
    root = Path(vtt.__file__).parent
    h = hashlib.sha256()
    for part in _CODE:
        path = root / part
        files = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix != ".pyc"
                       and "__pycache__" not in p.parts) if path.is_dir() else [path]
        for f in files:
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    for package in ("pybullet", "numpy"):
        h.update(f"{package}={metadata.version(package)}".encode())
    return h.hexdigest()


def folder_for(run_folder: str | Path) -> Path:
    """Where the random episodes of a run writing to `run_folder` are kept (see above)."""
    if os.environ.get("VTT_CACHE_DIR"):
        base = Path(os.environ["VTT_CACHE_DIR"])
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vtt"
    folder = base / "random-baseline"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.touch()
        probe.unlink()
        return folder
    except OSError:
        return Path(run_folder).resolve().parent / ".random-baseline"


def key(task: str, env_overrides: dict, seed: int, episodes: int) -> str:
    what = {"format": CACHE_FORMAT, "task": task, "env_overrides": env_overrides,
            "seed": int(seed), "episodes": int(episodes), "code": code_digest()}
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()


def load(folder: str | Path, k: str) -> dict | None:
    """The cached result under key `k`, or None (absent or unreadable)."""
    path = Path(folder) / f"{k}.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("key") == k else None


def save(folder: str | Path, k: str, result: dict) -> None:
    """Keep `result` under key `k` (written beside and moved into place)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{k}.tmp"
    tmp.write_text(json.dumps({"key": k, **result}, sort_keys=True))
    tmp.replace(folder / f"{k}.json")


@contextlib.contextmanager
def computing(folder: str | Path, k: str, stop=None, poll_s: float = 0.5):
    """Hold the lock of key `k` in `folder` (waiting while another process holds it); yields
    whether it is held: False when `stop` (an event, optional) was set while waiting."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / f".{k}.lock").open("a") as f:
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if stop is not None and stop.is_set():
                    yield False
                    return
                time.sleep(poll_s)
        try:
            yield True
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
