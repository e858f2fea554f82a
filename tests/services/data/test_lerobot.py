"""LeRobot datasets in and out: a recorded set exported by `vtt dataset export` reads back
through `--demos` unchanged, the parquet and the metadata agree with LeRobot's v2.1 layout,
and a dataset that does not fit the run is refused in one line."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from services.cli import main
from services.data.demos import DemoError, read_demos, read_manifest, record_demos
from services.data.episodes import assemble
from services.replay.demo_store import DemoStore


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Two random reach episodes of 12 steps, and their LeRobot export."""
    root = tmp_path_factory.mktemp("lerobot")
    demos, out = root / "demos", root / "reach_lerobot"
    record_demos("reach", episodes=2, out=demos, policy="random", chunk_steps=5,
                 env_overrides={"max_episode_steps": 12}, progress=None)
    assert main(["dataset", "export", str(demos), str(out), "--format", "lerobot"]) == 0
    return demos, out


def _same_episodes(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for name in ("rgb", "wrench", "contact", "action", "reward"):
            assert getattr(x, name).dtype == getattr(y, name).dtype, name
            assert np.array_equal(getattr(x, name), getattr(y, name)), name
        assert (x.terminated, x.truncated) == (y.terminated, y.truncated)


def test_a_demo_set_round_trips_exactly(sets):
    demos, out = sets
    manifest, chunks = read_demos(demos)
    back_manifest, back = read_demos(out)
    original, _ = assemble(chunks)
    again, skipped = assemble(back)
    assert skipped == 0 and len(original) == 2 and original[0].steps == 12
    _same_episodes(original, again)
    assert [e["success"] for e in back_manifest["episodes"]] == [
        e["success"] for e in manifest["episodes"]]
    assert [e["return"] for e in back_manifest["episodes"]] == [
        e["return"] for e in manifest["episodes"]]
    assert (back_manifest["task"], back_manifest["action_dim"], back_manifest["image_shape"],
            back_manifest["steps"]) == ("reach", 3, [3, 84, 84], manifest["steps"])
    assert back_manifest == read_manifest(out) | {"episodes": back_manifest["episodes"]}
    loaded = [DemoStore.load(f, "reach", 3, 4, (3, 84, 84)) for f in (demos, out)]
    assert loaded[0].summary["windows"] == loaded[1].summary["windows"] > 0


def test_the_files_follow_lerobots_layout(sets):
    demos, out = sets
    info = json.loads((out / "meta/info.json").read_text())
    episodes = [json.loads(x) for x in (out / "meta/episodes.jsonl").read_text().splitlines()]
    stats = [json.loads(x) for x in (out / "meta/episodes_stats.jsonl").read_text().splitlines()]
    tasks = [json.loads(x) for x in (out / "meta/tasks.jsonl").read_text().splitlines()]
    assert info["codebase_version"] == "v2.1" and info["fps"] == 20 and info["video_path"] is None
    assert tasks == [{"task_index": 0, "task": "reach"}]
    assert info["total_episodes"] == len(episodes) == 2 and info["splits"] == {"train": "0:2"}
    original, _ = assemble(read_demos(demos)[1])
    index = []
    for k, (ep, rec, st) in enumerate(zip(original, episodes, stats, strict=True)):
        path = out / info["data_path"].format(episode_chunk=0, episode_index=k)
        table = pq.read_table(path)
        hf = json.loads(table.schema.metadata[b"huggingface"])["info"]["features"]
        assert hf["observation.image"] == {"_type": "Image"}
        assert set(table.column_names) == set(info["features"])
        n = table.num_rows
        assert n == rec["length"] == ep.steps + 1 == st["stats"]["index"]["count"][0]
        assert rec["tasks"] == ["reach"] and rec["truncated"] and rec["success"] is False
        cols = table.to_pydict()
        assert cols["frame_index"] == list(range(n)) and set(cols["episode_index"]) == {k}
        assert np.allclose(cols["timestamp"], np.arange(n) / 20)
        frames = np.stack([np.asarray(Image.open(io.BytesIO(im["bytes"])))
                           for im in cols["observation.image"]]).transpose(0, 3, 1, 2)
        assert np.array_equal(frames, ep.rgb)
        assert np.array_equal(np.asarray(cols["observation.wrench"], np.float32), ep.wrench)
        assert np.array_equal(np.asarray(cols["action"], np.float32)[:-1], ep.action)
        assert not np.any(cols["action"][-1]) and cols["next.reward"][-1] == 0
        assert np.array_equal(np.asarray(cols["next.reward"][:-1], np.float32), ep.reward)
        assert cols["next.done"] == [False] * (n - 2) + [True, True]
        assert np.array_equal(st["stats"]["observation.image"]["mean"],
                              (ep.rgb / 255.0).mean(axis=(0, 2, 3)).reshape(3, 1, 1))
        assert np.allclose(st["stats"]["observation.wrench"]["max"], ep.wrench.max(0))
        index += cols["index"]
    assert index == list(range(info["total_frames"]))


def test_a_dataset_as_lerobots_tools_write_it_reads_as_its_frames(sets, tmp_path):
    """Without our per-episode keys: N frames are N-1 steps, the end is next.done."""
    _, out = sets
    plain = tmp_path / "plain"
    shutil.copytree(out, plain)
    rows = [json.loads(x) for x in (plain / "meta/episodes.jsonl").read_text().splitlines()]
    (plain / "meta/episodes.jsonl").write_text("".join(
        json.dumps({k: r[k] for k in ("episode_index", "tasks", "length")}) + "\n" for r in rows))
    ours, _ = assemble(read_demos(out)[1])
    theirs, _ = assemble(read_demos(plain)[1])
    for a, b in zip(ours, theirs, strict=True):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.action, b.action)
        assert b.terminated and not b.truncated  # LeRobot's next.done knows no truncation


def test_datasets_that_do_not_fit_are_refused_in_one_line(sets, tmp_path, capsys):
    _, out = sets
    code = main(["local", "--task", "pushing", "--demos", str(out), "--runs", str(tmp_path),
                 "--metrics-port", "-1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].endswith("recorded for task 'reach', this run has 'pushing'")
    no_wrench = tmp_path / "no_wrench"
    shutil.copytree(out, no_wrench)
    info = json.loads((no_wrench / "meta/info.json").read_text())
    del info["features"]["observation.wrench"]
    (no_wrench / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DemoError, match="needs a observation.wrench feature of shape"):
        read_manifest(no_wrench)
    assert main(["dataset", "export", str(out), str(tmp_path / "x")]) == 2  # not a source
    assert main(["dataset", "export", str(sets[0]), str(out)]) == 2  # not empty
    assert "is not empty" in capsys.readouterr().err


def test_a_video_dataset_as_lerobot_records_it_is_read(sets, tmp_path):
    """The camera as AV1 mp4 per episode (LeRobot's default codec), no image column."""
    import av

    _, out = sets
    vid = tmp_path / "video"
    shutil.copytree(out, vid)
    info = json.loads((vid / "meta/info.json").read_text())
    info["features"]["observation.image"]["dtype"] = "video"
    info["video_path"] = ("videos/chunk-{episode_chunk:03d}/{video_key}/"
                          "episode_{episode_index:06d}.mp4")
    ours, _ = assemble(read_demos(out)[1])
    for k, ep in enumerate(ours):
        path = vid / info["data_path"].format(episode_chunk=0, episode_index=k)
        pq.write_table(pq.read_table(path).drop_columns(["observation.image"]), path)
        mp4 = vid / info["video_path"].format(episode_chunk=0, video_key="observation.image",
                                              episode_index=k)
        mp4.parent.mkdir(parents=True, exist_ok=True)
        with av.open(str(mp4), "w") as box:
            # SVT-AV1 leaves the calling thread under SCHED_FIFO when run as root
            # (tests/conftest.py puts pytest's main thread back after this test)
            stream = box.add_stream("libsvtav1", rate=info["fps"])
            stream.width, stream.height, stream.pix_fmt = 84, 84, "yuv420p"
            for frame in ep.rgb:
                box.mux(stream.encode(av.VideoFrame.from_ndarray(
                    np.ascontiguousarray(frame.transpose(1, 2, 0)), format="rgb24")))
            box.mux(stream.encode())
    (vid / "meta/info.json").write_text(json.dumps(info))
    theirs, _ = assemble(read_demos(vid)[1])
    for a, b in zip(ours, theirs, strict=True):
        assert b.rgb.shape == a.rgb.shape and b.rgb.dtype == np.uint8
        err = np.abs(b.rgb.astype(float) - a.rgb).mean()
        assert 0 < err < 8  # lossy (AV1 at CRF 35: ~2.7 of 255 here)
        assert np.array_equal(a.action, b.action) and np.array_equal(a.wrench, b.wrench)
