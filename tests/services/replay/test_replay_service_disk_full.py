"""A full disk under the replay and under the learner's checkpoints, on a real small tmpfs
(the tests run as root; skipped where mounting is not allowed): refused with a reason, not a
crash; served from memory meanwhile; accepted again once space is freed; nothing torn."""

from __future__ import annotations

import logging
import os
import subprocess

import numpy as np
import pytest
from replay_probe import RUN

from services.replay.client import ReplayClient
from services.replay.synthetic import ChunkMaker
from vtt.replay import SegmentLog

MiB = 1 << 20


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MiB tmpfs at tmp_path/disk, most of it taken by a filler file."""
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(disk)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    filler = disk / "filler"
    filler.write_bytes(b"\0" * (2 * MiB))
    yield disk, filler
    subprocess.run(["umount", "-l", str(disk)], check=False)


def test_a_full_disk_fails_appends_whole_and_the_log_continues_after_space_is_freed(
        small_disk, caplog):
    disk, filler = small_disk
    rng = np.random.default_rng(0)
    log = SegmentLog(disk / "log", segment_bytes=8 * MiB, max_total_bytes=8 * MiB)
    written, failures = [], 0
    for _ in range(20):
        record = rng.integers(0, 256, 150_000, dtype=np.uint8).tobytes()
        try:
            log.append(record, sync=True)
            written.append(record)
        except OSError:
            failures += 1
    assert written and failures, (len(written), failures)  # some fit, the disk filled
    assert log.nbytes_on_disk == sum(len(r) + 12 for r in written)  # no torn bytes left
    filler.unlink()
    more = [rng.integers(0, 256, 150_000, dtype=np.uint8).tobytes() for _ in range(3)]
    for record in more:
        log.append(record, sync=True)
    log.close()
    with caplog.at_level(logging.WARNING, logger="vtt.replay.persist"):
        again = list(SegmentLog(disk / "log", segment_bytes=8 * MiB,
                                max_total_bytes=8 * MiB).records())
    assert again == written + more
    assert not caplog.records, [r.getMessage() for r in caplog.records]  # nothing torn


def test_the_replay_refuses_chunks_on_a_full_disk_serves_from_memory_and_recovers(
        small_disk, make_replay, probe, sessions):
    disk, filler = small_disk
    srv = make_replay(task="reach", data_dir=str(disk / "replay"), capacity_steps=400,
                      action_dim=3, max_disk_bytes=64 * MiB)
    maker = ChunkMaker(RUN, "a1", chunk_steps=16, episode_steps=32)
    client = ReplayClient(sessions[1], RUN)
    stored, refused = [], None
    for _ in range(12):  # ~340 KB a chunk: the 1 MiB left holds two or three
        for chunk in maker.episode_chunks():
            probe.send(chunk)
            # not acked: a resend is due (15 s: on a loaded 2-core host a first ack took
            # over 5 s once; only the one refused chunk waits it out)
            if probe.wait_ack(chunk.chunk_seq, 15.0) is None:
                refused = chunk
                break
            stored.append(chunk)
        if refused is not None:
            break
    assert stored and refused is not None
    st = client.status()
    assert "No space left" in st["disk_error"] and st["steps"] == sum(c.num_steps
                                                                      for c in stored)
    reg = srv.metrics.registry
    assert reg.get_sample_value("vtt_replay_rejected_total", {"reason": "disk_error"}) >= 1
    assert reg.get_sample_value("vtt_replay_disk_writable") == 0
    batch = client.sample("model", 2)  # memory still serves
    assert batch["rgb"].shape[0] == 2
    filler.unlink()
    probe.send(refused)  # the actor's resend, once space is freed
    assert probe.wait_ack(refused.chunk_seq, 10.0) is not None
    st = client.status()
    assert st["disk_error"] == "" and reg.get_sample_value("vtt_replay_disk_writable") == 1
    total = sum(c.num_steps for c in stored) + refused.num_steps
    assert st["steps"] == total
    srv.close()
    # a restart reloads every stored chunk, once each
    again = make_replay(task="reach", data_dir=str(disk / "replay"), capacity_steps=400,
                        action_dim=3, max_disk_bytes=64 * MiB)
    assert again.status_fields()["steps"] == total
    assert again.status_fields()["reload_skipped"] == 0


def test_a_checkpoint_that_does_not_fit_leaves_the_previous_one_loadable(small_disk):
    import torch

    from vtt.learning.checkpoint import save_checkpoint

    disk, _ = small_disk
    folder = disk / "ckpt"
    small = {"counters": {"learner_step": 1}, "w": torch.zeros(1000)}
    save_checkpoint(folder, small)
    big = {"counters": {"learner_step": 2}, "w": torch.zeros(400_000)}  # 1.6 MB: no room
    with pytest.raises(OSError):
        save_checkpoint(folder, big)
    assert sorted(p.name for p in folder.iterdir()) == ["latest.pt", "step_000000001.pt"]
    back = torch.load(folder / "latest.pt", weights_only=True)
    assert back["counters"]["learner_step"] == 1
    assert os.statvfs(disk).f_bfree > 0  # the failed tmp file was removed


@pytest.mark.slow  # its closing evaluation steps a reach episode: ~20-50 s on 2 cores
def test_a_learner_whose_checkpoints_do_not_fit_counts_them_and_keeps_training(
        small_disk, tmp_path):
    import threading

    from services.builder import agent_config
    from vtt.agent import random_batch
    from vtt.learning.learner import LatestWeights, ScheduleConfig, SlacLearner

    disk, _ = small_disk
    (disk / "ckpt").mkdir()
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoints").symlink_to(disk / "ckpt")
    agent_cfg = agent_config("tiny", "vtt", "reach")
    rng = np.random.default_rng(0)
    sizes = {"model": agent_cfg.latent.batch_size, "sac": agent_cfg.sac.batch_size,
             "misaligned": agent_cfg.latent.batch_size}
    schedule = ScheduleConfig(task="reach", run_dir=str(run_dir), min_env_steps=10,
                              pretrain_updates=1, eval_every_steps=0, eval_episodes=1,
                              eval_workers=1, checkpoint_every=1, max_updates=3)
    learner = SlacLearner(schedule, agent_cfg, publisher=LatestWeights(),
                          batches=lambda kind, stop: random_batch(
                              sizes[kind], agent_cfg.seq_len, agent_cfg.action_dim, rng))
    learner.observe_replay_steps(12)
    stop = threading.Event()
    while learner.step(stop):
        pass
    assert learner.counters["iterations"] == 3 and learner.phase == "done"
    assert learner.summary()["checkpoint_failures"] >= 3
    assert not any(p.name.endswith(".tmp") for p in (disk / "ckpt").iterdir())
    learner.close(checkpoint=False)
