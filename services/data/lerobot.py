"""LeRobot datasets (codebase v2.1, the per-episode parquet layout) written from whole
episodes (`services/data/episodes.py`); `services/data/lerobot_read.py` reads them back, and
LeRobot's v3.0 layout too.

    info = write_dataset(episodes, "out/reach_lerobot", task="reach", fps=20)

The folder, as LeRobot writes it (huggingface/lerobot, lerobot/common/datasets/utils.py):
`meta/info.json` (codebase_version, fps, features with dtype/shape/names, totals,
chunks_size, data_path, video_path, splits; written last: a folder without it is an
unfinished export), `meta/episodes.jsonl` (episode_index, tasks, length), `meta/tasks.jsonl`
(task_index, task), `meta/episodes_stats.jsonl` (per episode and feature: min, max, mean,
std, count; images per channel in [0, 1]) and `data/chunk-000/episode_000000.parquet`, one
row per frame, with Hugging Face `datasets` feature metadata so LeRobot decodes the images.

Frames. An episode of T steps is T+1 frames: frame t (t < T) holds the observation o_t
(o_0 the reset observation), the action a_t taken at it, `next.reward` r_{t+1} and
`next.done` (true at t = T-1 when the episode ended there); frame T holds the last
observation o_T, a zero action, `next.reward` 0 and `next.done` as frame T-1's. Images are
`image` features: lossless PNG in the parquet, so the round trip is exact. episodes.jsonl
also carries, per episode, `success` (null where the source does not record it), how it
ended (`terminated`, `truncated`) and `source` (the actor and episode ids it had).
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from services.data.episodes import Episode
from services.errors import DemoError

CODEBASE_VERSION = "v2.1"
CHUNKS_SIZE = 1000
INFO = "meta/info.json"
EPISODES = "meta/episodes.jsonl"
TASKS = "meta/tasks.jsonl"
EPISODES_STATS = "meta/episodes_stats.jsonl"
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
FORMAT = "lerobot/v2.1"  # the `format` of the manifest read_manifest makes
IMAGE, WRENCH, CONTACT = "observation.image", "observation.wrench", "observation.contact"
WRENCH_NAMES = ["fx", "fy", "fz", "tx", "ty", "tz"]
_INDEX_FEATURES = {  # LeRobot's DEFAULT_FEATURES
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # the `lerobot` extra
        raise DemoError("LeRobot datasets need pyarrow: pip install 'vtt-slac[lerobot]'") from exc
    return pa, pq


def features(action_dim: int, image_shape: tuple[int, ...]) -> dict:
    """info.json's `features` of an export (images as LeRobot's cameras: height, width,
    channels)."""
    c, h, w = image_shape
    return {
        IMAGE: {"dtype": "image", "shape": [h, w, c], "names": ["height", "width", "channels"]},
        WRENCH: {"dtype": "float32", "shape": [6], "names": WRENCH_NAMES},
        CONTACT: {"dtype": "bool", "shape": [1], "names": None},
        "action": {"dtype": "float32", "shape": [int(action_dim)], "names": None},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "next.success": {"dtype": "bool", "shape": [1], "names": None},
        **_INDEX_FEATURES,
    }


def _hf_feature(ft: dict) -> dict:
    """The Hugging Face `datasets` feature of one LeRobot feature (its parquet metadata)."""
    if ft["dtype"] == "image":
        return {"_type": "Image"}
    value = {"dtype": ft["dtype"], "_type": "Value"}
    if list(ft["shape"]) == [1]:
        return value
    return {"feature": value, "length": int(ft["shape"][0]), "_type": "Sequence"}


def _png(frame_chw: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(frame_chw.transpose(1, 2, 0))).save(
        buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _columns(ep: Episode, index0: int, episode_index: int, fps: int) -> dict[str, np.ndarray]:
    """The frame columns of one episode (images as uint8 (n, 3, H, W))."""
    n, t = ep.steps + 1, ep.steps
    action = np.zeros((n, ep.action.shape[1]), np.float32)
    action[:t] = ep.action
    reward = np.zeros(n, np.float32)
    reward[:t] = ep.reward
    done = np.zeros(n, bool)
    if ep.ended:
        done[t - 1:] = True
    success = np.zeros(n, bool)
    success[-1] = bool(ep.success)
    frame = np.arange(n, dtype=np.int64)
    return {IMAGE: ep.rgb, WRENCH: ep.wrench.astype(np.float32),
            CONTACT: ep.contact.astype(bool), "action": action, "next.reward": reward,
            "next.done": done, "next.success": success,
            "timestamp": (frame / fps).astype(np.float32), "frame_index": frame,
            "episode_index": np.full(n, episode_index, np.int64),
            "index": index0 + frame, "task_index": np.zeros(n, np.int64)}


def _table(cols: dict[str, np.ndarray], feats: dict):
    pa, _ = _pa()
    arrays, names = [], []
    for key, ft in feats.items():
        col = cols[key]
        if ft["dtype"] == "image":
            arr = pa.StructArray.from_arrays(
                [pa.array([_png(f) for f in col], pa.binary()),
                 pa.array([None] * len(col), pa.string())], ["bytes", "path"])
        elif list(ft["shape"]) == [1]:
            arr = pa.array(col.reshape(-1))
        else:
            arr = pa.FixedSizeListArray.from_arrays(pa.array(col.reshape(-1)), int(ft["shape"][0]))
        arrays.append(arr)
        names.append(key)
    hf = {"info": {"features": {k: _hf_feature(ft) for k, ft in feats.items()}}}
    return pa.Table.from_arrays(arrays, names=names,
                                metadata={"huggingface": json.dumps(hf)})


def _stats(cols: dict[str, np.ndarray], feats: dict) -> dict:
    """LeRobot's per-episode stats (compute_stats.compute_episode_stats): min, max, mean, std
    over the frames, images per channel scaled to [0, 1]."""
    out = {}
    for key, ft in feats.items():
        x = cols[key]
        if ft["dtype"] == "image":
            x = x.astype(np.float64) / 255.0
            s = {f: getattr(np, f)(x, axis=(0, 2, 3), keepdims=True)[0]
                 for f in ("min", "max", "mean", "std")}
        else:
            x = x.astype(np.float64).reshape(len(x), -1)
            s = {f: getattr(np, f)(x, axis=0) for f in ("min", "max", "mean", "std")}
        out[key] = {f: v.tolist() for f, v in s.items()} | {"count": [len(x)]}
    return out


def _jsonl(path: Path, rows: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def write_dataset(episodes: list[Episode], out, task: str, fps: int,
                  robot_type: str = "franka_panda") -> dict:
    """Write `episodes` (of one task, one action size) as a LeRobot v2.1 dataset in the new
    folder `out`; returns info.json's content."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise DemoError(f"{out} is not empty; choose a new folder")
    if not episodes:
        raise DemoError("no whole episode to export")
    dims = {ep.action.shape[1] for ep in episodes}
    if len(dims) != 1 or {ep.task for ep in episodes} != {task}:
        raise DemoError(f"episodes of several tasks or action sizes: {sorted(dims)}")
    _, pq = _pa()
    feats = features(dims.pop(), tuple(episodes[0].rgb.shape[1:]))
    (out / "meta").mkdir(parents=True, exist_ok=True)
    rows, stats, total = [], [], 0
    for k, ep in enumerate(episodes):
        cols = _columns(ep, total, k, fps)
        path = out / DATA_PATH.format(episode_chunk=k // CHUNKS_SIZE, episode_index=k)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_table(cols, feats), path)
        n = ep.steps + 1
        rows.append({"episode_index": k, "tasks": [task], "length": n, "success": ep.success,
                     "terminated": ep.terminated, "truncated": ep.truncated,
                     "source": ep.source})
        stats.append({"episode_index": k, "stats": _stats(cols, feats)})
        total += n
    _jsonl(out / EPISODES, rows)
    _jsonl(out / EPISODES_STATS, stats)
    _jsonl(out / TASKS, [{"task_index": 0, "task": task}])
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
        "total_episodes": len(episodes), "total_frames": total, "total_tasks": 1,
        "total_videos": 0, "total_chunks": math.ceil(len(episodes) / CHUNKS_SIZE),
        "chunks_size": CHUNKS_SIZE, "fps": int(fps), "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH, "video_path": None, "features": feats,
    }
    tmp = out / (INFO + ".tmp")
    tmp.write_text(json.dumps(info, indent=4))
    os.replace(tmp, out / INFO)
    return info
