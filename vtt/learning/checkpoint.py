"""Atomic learner checkpoints: model, optimisers, step counters, weights version, config.

A checkpoint is one `torch.save` file of tensors and plain Python types (no pickled
objects), loaded back with `torch.load(weights_only=True)`. It is written to a temporary
file in the same folder and moved into place with `os.replace`, so a crash mid-write leaves
the previous checkpoint intact. `latest.pt` always names the newest one.

`best.pt` (written by `save_best`) is the checkpoint whose evaluation scored best so far, by
the rule of `better_eval`: the higher eval success rate; at equal success the higher mean
return; at equal success and return the later evaluation. Its state carries the evaluation
that chose it under `"best"` ({"success_rate", "mean_return", "env_steps", "learner_step"}).
`resolve(path, which)` turns a run folder, its `checkpoints/` folder or a file into the file
to load (`which`: "best", "latest" or None = best when present, else latest).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

LATEST = "latest.pt"
BEST = "best.pt"
WHICH = ("best", "latest")


def write_json(path: str | Path, data: dict) -> None:
    """`data` as `path` (indented, keys sorted), written beside it and moved into place, so a
    reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str))
    tmp.replace(path)


def _atomic_save(state: dict[str, Any], path: Path) -> None:
    import torch  # here, not at the top: light modules (services/launch/up.py) import write_json

    tmp = path.with_name(f".{path.name}.tmp")
    try:
        try:
            torch.save(state, tmp)
        except RuntimeError as exc:  # torch's writer reports a full disk as a RuntimeError
            raise OSError(f"cannot write {tmp}: {exc}") from exc
        os.replace(tmp, path)
    except BaseException:  # the old file stays whole, and no half-written tmp stays behind
        tmp.unlink(missing_ok=True)
        raise


def save_checkpoint(folder: str | Path, state: dict[str, Any], keep: int = 2) -> Path:
    """Write `state` as `<folder>/step_<learner_step>.pt` and `latest.pt`, atomically."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    step = int(state["counters"]["learner_step"])
    target = folder / f"step_{step:09d}.pt"
    _atomic_save(state, target)
    _atomic_save(state, folder / LATEST)
    old = sorted(folder.glob("step_*.pt"))
    for path in old[:-keep] if keep > 0 else []:
        path.unlink(missing_ok=True)
    return target


def better_eval(candidate: dict, incumbent: dict | None) -> bool:
    """Whether evaluation `candidate` beats `incumbent` ({"success_rate", "mean_return"}):
    higher success wins; equal success, higher return wins; equal both, the candidate (the
    later evaluation) wins. No incumbent: the candidate wins."""
    if incumbent is None:
        return True
    cand = (float(candidate["success_rate"]), float(candidate["mean_return"]))
    inc = (float(incumbent["success_rate"]), float(incumbent["mean_return"]))
    return cand >= inc


def save_best(folder: str | Path, state: dict[str, Any]) -> Path:
    """Write `state` (with its "best" evaluation record) as `<folder>/best.pt`, atomically."""
    if "best" not in state:
        raise ValueError("a best checkpoint's state needs the 'best' evaluation record")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _atomic_save(state, folder / BEST)
    return folder / BEST


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> dict[str, Any]:
    """Load a checkpoint file, or `latest.pt` in a folder (no arbitrary unpickling); a file
    that is not a vtt checkpoint raises ValueError with a one-line reason."""
    import torch

    path = Path(path)
    if path.is_dir():
        path = path / LATEST
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch.load's errors on a bad file vary
        first = (str(exc).strip().splitlines() or [""])[0]
        raise ValueError(f"cannot read the checkpoint {path}: "
                         f"{type(exc).__name__} {first}".rstrip()) from exc
    if not isinstance(state, dict):
        raise ValueError(f"{path} is not a vtt checkpoint (a {type(state).__name__})")
    for key in ("agent", "counters", "config"):
        if key not in state:
            raise ValueError(f"checkpoint {path} lacks {key!r}; has {sorted(state)}")
    return state


def find_latest(folder: str | Path) -> Path | None:
    path = Path(folder) / LATEST
    return path if path.exists() else None


def find_best(folder: str | Path) -> Path | None:
    path = Path(folder) / BEST
    return path if path.exists() else None


def resolve(path: str | Path, which: str | None = None) -> Path:
    """The checkpoint file meant by `path`: a file as given; a run folder or its
    `checkpoints/` folder -> its best.pt or latest.pt (`which`; None: best when present)."""
    if which is not None and which not in WHICH:
        raise ValueError(f"which must be one of {WHICH} or None, got {which!r}")
    path = Path(path)
    if path.is_file():
        if which is not None:
            raise ValueError(f"{path} is a checkpoint file; --which applies to a run folder")
        return path
    if not path.is_dir():
        raise FileNotFoundError(f"no checkpoint file or run folder at {path}")
    folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    best, latest = find_best(folder), find_latest(folder)
    if which == "best" or (which is None and best is not None):
        if best is None:
            raise FileNotFoundError(f"no {BEST} in {folder} (no evaluation has run); "
                                    f"use the latest checkpoint")
        return best
    if latest is None:
        raise FileNotFoundError(f"no {LATEST} in {folder}")
    return latest
