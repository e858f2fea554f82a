"""A run's replay log, as the replay service persists it, exported to a LeRobot dataset and
read back through `--demos`: the whole episodes unchanged (interleaved, resent, one still
under way), an episode whose first chunk is gone skipped and counted."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from replay_probe import RUN

from services.cli import main
from services.data.demos import read_demos, record_demos
from services.data.episodes import assemble
from services.replay.config import ReplayConfig
from services.replay.server import ReplayServer
from vtt.replay import SegmentLog


@pytest.fixture(scope="module")
def demo_chunks(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "reach"
    record_demos("reach", episodes=2, out=out, policy="random", chunk_steps=5,
                 env_overrides={"max_episode_steps": 12}, progress=None)
    return read_demos(out)[1]


def test_a_replay_log_round_trips_through_lerobot(sessions, probe, demo_chunks, tmp_path,
                                                  capsys):
    run = tmp_path / "run"
    by_ep = [[c for c in demo_chunks if c.episode_id == k] for k in (0, 1)]
    order = [c for pair in zip(*by_ep, strict=True) for c in pair]  # two envs, interleaved
    order += by_ep[0][:2]  # a third episode, still under way when the log is read
    sent = []
    for seq, c in enumerate(order):
        episode = 10 + c.episode_id if seq < 6 else 12
        sent.append(dataclasses.replace(c, run=RUN, actor_id=probe.actor_id, chunk_seq=seq,
                                        episode_id=episode))
    cfg = ReplayConfig(run=RUN, capacity_steps=2000, task="reach", sample_threads=1,
                       data_dir=str(run / "replay"))
    srv = ReplayServer(sessions[0], cfg).start()
    try:
        for chunk in sent:
            assert probe.send_until_acked(chunk).status == "stored"
        probe.send(sent[1])  # a resend: the replay drops it, nothing more is logged
        assert probe.wait_ack(1, count=2).status == "duplicate"
    finally:
        srv.close()
    log = SegmentLog(run / "replay")  # an episode whose first chunk the disk bound deleted
    log.append(dataclasses.replace(by_ep[1][1], run=RUN, actor_id=probe.actor_id,
                                   chunk_seq=99, episode_id=13).encode())
    log.close()
    newest = sorted((run / "replay").glob("seg-*.log"))[-1]
    with open(newest, "ab") as f:  # a record being written as the export reads
        f.write(b"VTR1\xff\x00\x00\x00")
    size = newest.stat().st_size

    out = tmp_path / "lerobot"
    assert main(["dataset", "export", str(run), str(out), "--json"]) == 0
    assert newest.stat().st_size == size  # the export never writes to the log
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["kind"] == "replay" and summary["episodes"] == 3
    assert summary["skipped"] == 1 and summary["unfinished"] == 1

    manifest, back = read_demos(out)
    want, _ = assemble(sent)
    got, _ = assemble(back)
    assert [e.steps for e in got] == [12, 12, 10]
    for x, y in zip(want, got, strict=True):
        for name in ("rgb", "wrench", "contact", "action", "reward"):
            assert np.array_equal(getattr(x, name), getattr(y, name)), name
        assert (x.terminated, x.truncated) == (y.terminated, y.truncated)
    assert (got[2].terminated, got[2].truncated) == (False, False)
    rows = [json.loads(x) for x in (out / "meta/episodes.jsonl").read_text().splitlines()]
    assert [r["source"] for r in rows] == [{"actor_id": probe.actor_id, "episode_id": k}
                                           for k in (10, 11, 12)]
    assert all(r["success"] is None for r in rows)  # a replay's chunks do not record it
    assert manifest["steps"] == 34
