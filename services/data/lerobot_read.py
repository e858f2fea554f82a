"""LeRobot datasets read into whole episodes (`services/data/episodes.py`) and StepChunks: the
v2.x layout (one parquet file per episode, what `services/data/lerobot.py` writes) and the
v3.0 layout (current LeRobot's: many episodes per file).

    is_dataset(folder)                       # meta/info.json is there
    manifest = read_manifest(folder)         # the metadata only, as services/data/demos.py's
    manifest, chunks = read_dataset(folder)  # every episode cut into StepChunks

v2.x: `meta/episodes.jsonl` (episode_index, tasks, length, ...), `meta/tasks.jsonl`, and
`data_path` (`data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`) one file
per episode; a `video` camera is one mp4 per episode (`video_path` with `episode_chunk`,
`video_key`, `episode_index`).
v3.0: `meta/episodes/chunk-*/file-*.parquet` rows (episode_index, tasks, length,
`data/chunk_index`, `data/file_index`, `dataset_from_index`, `dataset_to_index` and, per
video feature K, `videos/K/chunk_index`, `videos/K/file_index`, `videos/K/from_timestamp`,
`videos/K/to_timestamp`); `data_path` (`data/chunk-{chunk_index:03d}/file-{file_index:03d}
.parquet`) holds the frames of many episodes (told apart by `episode_index`); `video_path`
(`videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4`) many episodes one
after another, an episode's frames from `from_timestamp` x fps on.

Either way an episode of N frames becomes N-1 steps, step t the action and `next.reward` of
frame t and the observation of frame t+1; the last frame's action and reward are dropped (in
our exports they are padding). The end: the episode record's `terminated`/`truncated` where
present, else terminated when any frame is `next.done`, else truncated. Needed: one task,
`observation.image` (or the only camera feature; `image` or `video`, RGB of the run's size),
`observation.wrench` (6), `action`, `next.reward`; `observation.contact` is optional (false
without it). pyarrow reads the parquet, PyAV the videos.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from services.data.episodes import Episode, cut
from services.data.lerobot import (
    CHUNKS_SIZE,
    CONTACT,
    EPISODES,
    FORMAT,
    IMAGE,
    INFO,
    TASKS,
    WRENCH,
    _pa,
)
from services.errors import DemoError

V3_EPISODES = "meta/episodes"  # chunk-*/file-*.parquet below it


def is_dataset(folder) -> bool:
    return (Path(folder) / INFO).is_file()


def _v3(info: dict) -> bool:
    return str(info.get("codebase_version", "")).startswith("v3.")


def _load(folder: Path) -> tuple[dict, list[dict], set[str]]:
    """info.json, the episode records in episode order, and the dataset's task names (for
    records that name none)."""
    where = f"--demos {folder}"
    try:
        info = json.loads((folder / INFO).read_text())
        version = str(info.get("codebase_version", ""))
        if _v3(info):
            _, pq = _pa()
            files = sorted((folder / V3_EPISODES).glob("chunk-*/file-*.parquet"))
            if not files:
                raise ValueError(f"no {V3_EPISODES}/chunk-*/file-*.parquet")
            episodes = [r for f in files for r in pq.read_table(f).to_pylist()]
            tasks = set()
        elif version.startswith("v2."):
            episodes = [json.loads(line) for line in (folder / EPISODES).read_text()
                        .splitlines() if line.strip()]
            tasks = {json.loads(line)["task"] for line in (folder / TASKS).read_text()
                     .splitlines() if line.strip()}
        else:
            raise DemoError(f"{where}: LeRobot codebase {version or '?'} is not read; this "
                            f"reads v2.0, v2.1 (per-episode files) and v3.0")
    except DemoError:
        raise
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DemoError(f"{where}: not a readable LeRobot dataset: {exc}") from exc
    return info, sorted(episodes, key=lambda r: int(r["episode_index"])), tasks


def _camera(info: dict, where: str) -> tuple[str, tuple[int, int, int]]:
    """The image feature's key and its (C, H, W)."""
    feats = info.get("features", {})
    cams = [k for k, ft in feats.items() if ft.get("dtype") in ("image", "video")]
    key = IMAGE if IMAGE in cams else (cams[0] if len(cams) == 1 else None)
    if key is None:
        raise DemoError(f"{where}: no {IMAGE} feature (cameras: {cams or 'none'})")
    shape = [int(v) for v in feats[key]["shape"]]
    names = feats[key].get("names") or []
    chw = shape if (names and names[0] in ("channel", "channels")) or shape[0] == 3 else None
    c, h, w = chw if chw else (shape[2], shape[0], shape[1])
    return key, (c, h, w)


def _need(info: dict, key: str, shape: list[int] | None, where: str, why: str) -> None:
    ft = info.get("features", {}).get(key)
    if ft is None or (shape is not None and [int(v) for v in ft["shape"]] != shape):
        got = "none" if ft is None else f"shape {ft['shape']}"
        raise DemoError(f"{where}: needs a {key} feature{' of shape ' + str(shape) if shape else ''}"
                        f" ({why}); it has {got}")


def read_manifest(folder, chunk_steps: int | None = None) -> dict:
    """services/data/demos.py's manifest of a LeRobot dataset, from its metadata only."""
    from services.builder import CHUNK_STEPS

    folder = Path(folder)
    where = f"--demos {folder}"
    _pa()  # the episodes are read later (the replay's table): say now that pyarrow is missing
    info, episodes, tasks = _load(folder)
    names = sorted({t for r in episodes for t in (r.get("tasks") or [])} or tasks)
    if len(names) != 1:
        raise DemoError(f"{where}: holds {len(names)} tasks {names}; a set is of one task")
    _, image_shape = _camera(info, where)
    _need(info, WRENCH, [6], where, "the wrist wrench fx..tz")
    _need(info, "action", None, where, "the actions")
    _need(info, "next.reward", [1], where, "the reward after each action")
    k = int(chunk_steps or CHUNK_STEPS)
    records = []
    for r in episodes:
        steps = int(r["length"]) - 1
        if steps < 1:
            raise DemoError(f"{where}: episode {r['episode_index']} has {r['length']} frame: "
                            f"no step")
        records.append({"episode": int(r["episode_index"]), "seed": None,
                        "success": bool(r.get("success")), "return": None, "length": steps,
                        "chunks": math.ceil(steps / k), "end": None})
    version = str(info.get("codebase_version"))
    return {
        "format": FORMAT if not _v3(info) else f"lerobot/{version}", "task": names[0],
        "source": {"lerobot": str(folder)}, "env_overrides": {}, "policy": "lerobot",
        "seed": None, "action_dim": int(info["features"]["action"]["shape"][0]),
        "image_shape": list(image_shape), "chunk_steps": k, "episodes": records,
        "success_rate": sum(r["success"] for r in records) / max(len(records), 1),
        "steps": sum(r["length"] for r in records), "chunks": sum(r["chunks"] for r in records),
        "fps": info.get("fps"),
    }


class _Videos:
    """Decoded frames of a dataset's video files, one file open at a time (a v3 file holds
    many episodes one after another: they are read in order)."""

    def __init__(self):
        self.path, self.frames = None, []

    def frames_of(self, path: Path) -> list[np.ndarray]:
        import av

        if path != self.path:
            with av.open(str(path)) as box:
                self.frames = [f.to_ndarray(format="rgb24") for f in box.decode(video=0)]
            self.path = path
        return self.frames


def _images(table, key: str, folder: Path, info: dict, r: dict, n: int, where: str,
            videos: _Videos) -> np.ndarray:
    """uint8 (n, 3, H, W) of one episode's camera feature."""
    from PIL import Image

    if info["features"][key]["dtype"] == "image":
        data = table.column(key).combine_chunks().field("bytes").to_pylist()
        frames = [np.asarray(Image.open(io.BytesIO(b)).convert("RGB")) for b in data]
    else:
        k = int(r["episode_index"])
        if _v3(info):
            path = folder / info["video_path"].format(
                video_key=key, chunk_index=int(r[f"videos/{key}/chunk_index"]),
                file_index=int(r[f"videos/{key}/file_index"]))
            first = round(float(r[f"videos/{key}/from_timestamp"]) * float(info["fps"]))
        else:
            path = folder / info["video_path"].format(
                episode_chunk=k // int(info.get("chunks_size", CHUNKS_SIZE)),
                video_key=key, episode_index=k)
            first = 0
        try:
            frames = videos.frames_of(path)[first:first + n]
        except OSError as exc:
            raise DemoError(f"{where}: cannot read {path}: {exc}") from exc
        if len(frames) != n:
            raise DemoError(f"{where}: {path} has {len(frames)} frames of episode {k} from "
                            f"frame {first}, the episode {n}")
    return np.stack(frames).transpose(0, 3, 1, 2)


def _vector(table, key: str, n: int, dtype) -> np.ndarray:
    col = table.column(key).combine_chunks()
    flat = col.flatten() if hasattr(col, "flatten") else col
    return np.asarray(flat.to_numpy(zero_copy_only=False), dtype).reshape(n, -1)


def _frames(folder: Path, info: dict, r: dict, pq, tables: dict, where: str):
    """The episode's rows of its data file (v3: one of many episodes in it), by frame."""
    k = int(r["episode_index"])
    if _v3(info):
        path = folder / info["data_path"].format(chunk_index=int(r["data/chunk_index"]),
                                                 file_index=int(r["data/file_index"]))
    else:
        path = folder / info["data_path"].format(
            episode_chunk=k // int(info.get("chunks_size", CHUNKS_SIZE)), episode_index=k)
    if path not in tables:
        tables.clear()  # one file at a time: the episodes are read in file order
        try:
            tables[path] = pq.read_table(path)
        except (OSError, ValueError) as exc:
            raise DemoError(f"{where}: cannot read {path}: {exc}") from exc
    table = tables[path]
    if _v3(info):
        table = table.filter(np.asarray(table.column("episode_index").to_numpy()) == k)
    if table.num_rows != int(r["length"]):
        raise DemoError(f"{where}: {path} has {table.num_rows} frames of episode {k}, its "
                        f"record says {r['length']}")
    order = np.argsort(table.column("frame_index").to_numpy()) if (
        "frame_index" in table.column_names) else np.arange(table.num_rows)
    return table.take(order)


def read_episodes(folder, manifest: dict) -> list[Episode]:
    """Every episode of the dataset (frames to steps as the module docstring says)."""
    _, pq = _pa()
    folder = Path(folder)
    where = f"--demos {folder}"
    info, episodes, _ = _load(folder)
    key, _ = _camera(info, where)
    out, tables, videos = [], {}, _Videos()
    for r in episodes:
        k, n = int(r["episode_index"]), int(r["length"])
        table = _frames(folder, info, r, pq, tables, where)
        done = (_vector(table, "next.done", n, bool)[:, 0] if "next.done" in table.column_names
                else np.zeros(n, bool))
        terminated = bool(r.get("terminated", done.any()))
        truncated = bool(r.get("truncated", not terminated))
        contact = (_vector(table, CONTACT, n, bool)[:, 0] if CONTACT in table.column_names
                   else np.zeros(n, bool))
        if "success" in r:
            success = r["success"]
        elif "next.success" in table.column_names:
            success = bool(_vector(table, "next.success", n, bool).any())
        else:
            success = None
        out.append(Episode(
            task=manifest["task"],
            rgb=np.ascontiguousarray(_images(table, key, folder, info, r, n, where, videos)),
            wrench=_vector(table, WRENCH, n, np.float32),
            contact=contact, action=_vector(table, "action", n, np.float32)[:-1],
            reward=_vector(table, "next.reward", n, np.float32)[:-1, 0],
            terminated=terminated, truncated=truncated,
            source=r.get("source") or {"lerobot_episode": k}, success=success))
    return out


def read_dataset(folder, chunk_steps: int | None = None, run: str = "demos"):
    """The manifest and the StepChunks of every episode (actor "demo", episode ids 0..N-1),
    as services/data/demos.read_demos gives a recorded set."""
    manifest = read_manifest(folder, chunk_steps)
    k = manifest["chunk_steps"]
    chunks = []
    for n, ep in enumerate(read_episodes(folder, manifest)):
        rec = manifest["episodes"][n]
        rec["return"] = round(float(ep.reward.sum()), 4)
        rec["end"] = ("success" if ep.success else "terminated" if ep.terminated
                      else "truncated")
        chunks += cut(ep, k, n, len(chunks), manifest["task"], run)
    return manifest, chunks
