"""Weights as {name: tensor} dicts: safetensors files, a content digest, numpy for the wire.

- `save(path, tensors)` / `load(path)`: safetensors on disk (no pickle), written atomically.
- `digest(tensors)`: sha256 over the sorted names, dtypes, shapes and raw bytes; the same for a
  dict of torch tensors and the equal dict of numpy arrays, so a receiver can check what it got.
- `to_numpy(tensors)` / `from_numpy(arrays)`: conversion for `proto` messages (copies nothing
  that need not be copied; numpy has no bfloat16, so such tensors are refused).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file


def _dtype_name(value: torch.Tensor | np.ndarray) -> str:
    if isinstance(value, torch.Tensor):
        return str(value.dtype).removeprefix("torch.")
    return np.dtype(value.dtype).name


def _raw_bytes(value: torch.Tensor | np.ndarray) -> memoryview:
    if isinstance(value, torch.Tensor):
        t = value.detach().to("cpu").contiguous()
        return memoryview(t.reshape(-1).view(torch.uint8).numpy())
    return memoryview(np.ascontiguousarray(value).reshape(-1).view(np.uint8))


def digest(tensors: Mapping[str, torch.Tensor | np.ndarray]) -> str:
    """Hex sha256 of the names, dtypes, shapes and bytes of `tensors`, in sorted name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        value = tensors[name]
        if not isinstance(value, torch.Tensor | np.ndarray):
            raise ValueError(f"weight {name!r} is a {type(value).__name__}, not a tensor/array")
        header = f"{name}\0{_dtype_name(value)}\0{tuple(value.shape)}\0"
        h.update(header.encode())
        h.update(_raw_bytes(value))
    return h.hexdigest()


def to_numpy(tensors: Mapping[str, torch.Tensor]) -> dict[str, np.ndarray]:
    """{name: tensor} -> {name: C-contiguous numpy array} (CPU; shares memory when it can)."""
    out = {}
    for name, t in tensors.items():
        if t.dtype == torch.bfloat16:
            raise ValueError(f"weight {name!r} is bfloat16, which numpy cannot hold; cast it")
        out[name] = np.ascontiguousarray(t.detach().to("cpu").numpy())
    return out


def from_numpy(arrays: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """{name: numpy array} -> {name: CPU tensor}; read-only arrays (from the wire) are copied."""
    out = {}
    for name, a in arrays.items():
        if not isinstance(a, np.ndarray):
            raise ValueError(f"weight {name!r} is a {type(a).__name__}, not a numpy array")
        a = np.ascontiguousarray(a)
        out[name] = torch.from_numpy(a if a.flags.writeable else a.copy())
    return out


def save(path: str | os.PathLike, tensors: Mapping[str, torch.Tensor],
         metadata: Mapping[str, str] | None = None) -> None:
    """Write `tensors` to a safetensors file at `path` atomically (temp file, then rename)."""

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    contiguous = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    save_file(contiguous, str(tmp), metadata=dict(metadata) if metadata else None)
    os.replace(tmp, path)


def load(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Read a safetensors file into {name: CPU tensor}."""

    return load_file(str(path), device="cpu")


def load_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The string metadata stored in a safetensors file's header."""

    with safe_open(str(path), framework="pt") as f:
        return dict(f.metadata() or {})
