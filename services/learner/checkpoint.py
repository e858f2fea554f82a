"""Atomic learner checkpoints: model, optimisers, step counters, weights version, config.

A checkpoint is one `torch.save` file of tensors and plain Python types (no pickled
objects), loaded back with `torch.load(weights_only=True)`. It is written to a temporary
file in the same folder and moved into place with `os.replace`, so a crash mid-write leaves
the previous checkpoint intact. `latest.pt` always names the newest one.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

LATEST = "latest.pt"


def save_checkpoint(folder: str | Path, state: dict[str, Any], keep: int = 2) -> Path:
    """Write `state` as `<folder>/step_<learner_step>.pt` and `latest.pt`, atomically."""
    import torch

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    step = int(state["counters"]["learner_step"])
    target = folder / f"step_{step:09d}.pt"
    tmp = folder / f".{target.name}.tmp"
    torch.save(state, tmp)
    os.replace(tmp, target)
    tmp_latest = folder / f".{LATEST}.tmp"
    torch.save(state, tmp_latest)
    os.replace(tmp_latest, folder / LATEST)
    old = sorted(folder.glob("step_*.pt"))
    for path in old[:-keep] if keep > 0 else []:
        path.unlink(missing_ok=True)
    return target


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> dict[str, Any]:
    """Load a checkpoint file, or `latest.pt` in a folder (no arbitrary unpickling)."""
    import torch

    path = Path(path)
    if path.is_dir():
        path = path / LATEST
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}")
    state = torch.load(path, map_location=map_location, weights_only=True)
    for key in ("agent", "counters", "config"):
        if key not in state:
            raise ValueError(f"checkpoint {path} lacks {key!r}; has {sorted(state)}")
    return state


def find_latest(folder: str | Path) -> Path | None:
    path = Path(folder) / LATEST
    return path if path.exists() else None
