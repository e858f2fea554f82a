"""LeRobot's v3.0 layout (many episodes per data file and per video file, episode records in
parquet) read as `--demos`: the v2.1 export of a demonstration set laid out again as current
LeRobot writes it, image frames and video alike, reads back as the same episodes."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from services.cli import main
from services.data.demos import DemoError, read_demos, read_manifest, record_demos
from services.data.episodes import assemble

DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
KEY = "observation.image"


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """Three random reach episodes of 9, 10 and 11 steps, and their (v2.1) LeRobot export."""
    root = tmp_path_factory.mktemp("lerobot_v3")
    demos, out = root / "demos", root / "v21"
    record_demos("reach", episodes=3, out=demos, policy="random", chunk_steps=4,
                 env_overrides={"max_episode_steps": 11}, progress=None)
    assert main(["dataset", "export", str(demos), str(out), "--format", "lerobot"]) == 0
    return demos, out


def as_v3(v21, out, video: bool):
    """`v21` laid out as v3.0: every episode's frames in one data file (episodes 0, 1) and a
    second file (episode 2), the records in meta/episodes parquet, tasks in tasks.parquet;
    with `video`, the camera as one mp4 of all episodes one after another (libx264)."""
    info = json.loads((v21 / "meta/info.json").read_text())
    records = [json.loads(x) for x in (v21 / "meta/episodes.jsonl").read_text().splitlines()]
    tables = [pq.read_table(v21 / info["data_path"].format(episode_chunk=0, episode_index=k))
              for k in range(len(records))]
    files = {0: [0, 1], 1: [2]}  # file index -> episodes
    (out / "meta/episodes/chunk-000").mkdir(parents=True)
    rows, frames_before, frames = [], 0, []
    for f, eps in files.items():
        parts = [tables[k] for k in eps]
        if video:
            for t in parts:
                frames += [np.asarray(Image.open(io.BytesIO(b)).convert("RGB"))
                           for b in t.column(KEY).combine_chunks().field("bytes").to_pylist()]
            parts = [t.drop_columns([KEY]) for t in parts]
        path = out / DATA.format(chunk_index=0, file_index=f)
        path.parent.mkdir(parents=True, exist_ok=True)
        # the rows of one file's episodes, interleaved: a reader must pick them by episode
        table = pa.concat_tables(parts)
        pq.write_table(table.take(np.argsort(table.column("frame_index").to_numpy(),
                                             kind="stable")), path)
        for k in eps:
            n = records[k]["length"]
            row = {"episode_index": k, "tasks": records[k]["tasks"], "length": n,
                   "data/chunk_index": 0, "data/file_index": f,
                   "dataset_from_index": frames_before, "dataset_to_index": frames_before + n}
            if video:
                row |= {f"videos/{KEY}/chunk_index": 0, f"videos/{KEY}/file_index": 0,
                        f"videos/{KEY}/from_timestamp": frames_before / info["fps"],
                        f"videos/{KEY}/to_timestamp": (frames_before + n) / info["fps"]}
            rows.append(row)
            frames_before += n
    pq.write_table(pa.Table.from_pylist(rows), out / "meta/episodes/chunk-000/file-000.parquet")
    pq.write_table(pa.table({"task_index": [0], "task": [records[0]["tasks"][0]]}),
                   out / "meta/tasks.parquet")
    if video:
        import av

        mp4 = out / VIDEO.format(video_key=KEY, chunk_index=0, file_index=0)
        mp4.parent.mkdir(parents=True)
        with av.open(str(mp4), "w") as box:
            stream = box.add_stream("libx264", rate=info["fps"])
            stream.width, stream.height, stream.pix_fmt = 84, 84, "yuv420p"
            for frame in frames:
                box.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
            box.mux(stream.encode())
        info["features"][KEY]["dtype"] = "video"
    info |= {"codebase_version": "v3.0", "data_path": DATA,
             "video_path": VIDEO if video else None}
    (out / "meta/info.json").write_text(json.dumps(info))
    return out


def test_a_v3_dataset_with_image_frames_reads_as_the_same_episodes(export, tmp_path):
    demos, v21 = export
    v3 = as_v3(v21, tmp_path / "v3", video=False)
    ours, _ = assemble(read_demos(demos)[1])
    manifest, chunks = read_demos(v3)
    theirs, skipped = assemble(chunks)
    assert skipped == 0 and len(theirs) == 3 and [e.steps for e in theirs] == [
        e.steps for e in ours]
    for a, b in zip(ours, theirs, strict=True):
        for name in ("rgb", "wrench", "contact", "action", "reward"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert manifest["format"] == "lerobot/v3.0" and manifest["task"] == "reach"
    assert read_manifest(v3)["steps"] == sum(e.steps for e in ours)


def test_a_v3_dataset_with_one_video_of_every_episode_reads_each_from_its_timestamp(export,
                                                                                      tmp_path):
    demos, v21 = export
    v3 = as_v3(v21, tmp_path / "v3v", video=True)
    ours, _ = assemble(read_demos(demos)[1])
    theirs, _ = assemble(read_demos(v3)[1])
    for a, b in zip(ours, theirs, strict=True):
        assert b.rgb.shape == a.rgb.shape and b.rgb.dtype == np.uint8
        assert np.abs(b.rgb.astype(float) - a.rgb).mean() < 8  # lossy
        assert np.array_equal(a.action, b.action) and np.array_equal(a.wrench, b.wrench)
    # each episode's frames are its own: the first frame of episode 1 is nearer its own
    # first frame than episode 0's last
    d_own = np.abs(theirs[1].rgb[0].astype(float) - ours[1].rgb[0]).mean()
    d_other = np.abs(theirs[1].rgb[0].astype(float) - ours[0].rgb[-1]).mean()
    assert d_own < d_other


def test_an_unknown_codebase_is_refused_in_one_line(export, tmp_path):
    _, v21 = export
    odd = tmp_path / "odd"
    shutil.copytree(v21, odd)
    info = json.loads((odd / "meta/info.json").read_text())
    (odd / "meta/info.json").write_text(json.dumps(info | {"codebase_version": "v9.0"}))
    with pytest.raises(DemoError, match="LeRobot codebase v9.0 is not read"):
        read_manifest(odd)
