"""A restarted replay counts its reloaded steps as already sampled at the ratio, so its
learner gets no burst of updates on old data: only the limiter's tolerance, as before the
restart, until new steps arrive."""

from __future__ import annotations

from replay_probe import RUN

from proto.messages import ErrorReply
from services.replay.config import ReplayConfig
from services.replay.server import ReplayServer
from services.replay.synthetic import ChunkMaker

# 40 steps in 4 episodes; the ratio 1 window per step past min_size 10, tolerance 8 windows
CFG = dict(run=RUN, capacity_steps=2000, action_dim=3, sample_threads=1, min_size=10,
           samples_per_insert=1.0, error_buffer=8.0, insert_wait_s=0.05)


def _served(srv: ReplayServer, batch: int, tries: int) -> int:
    """Batches of `batch` windows the limiter serves now (at most `tries`)."""
    n = 0
    for _ in range(tries):
        if isinstance(srv.sample_arrays("model", batch, timeout=0.05), ErrorReply):
            break
        n += 1
    return n


def test_reloaded_steps_count_as_sampled_at_the_ratio(sessions, probe, tmp_path):
    data = str(tmp_path / "replay")
    unlimited = {**CFG, "samples_per_insert": 0.0, "error_buffer": None}
    first = ReplayServer(sessions[0], ReplayConfig(**unlimited, data_dir=data)).start()
    try:
        maker = ChunkMaker(RUN, probe.actor_id, chunk_steps=5, episode_steps=10)
        for _ in range(4):
            for chunk in maker.episode_chunks():
                assert probe.send_until_acked(chunk).status == "stored"
    finally:
        first.close()

    again = ReplayServer(sessions[0], ReplayConfig(**CFG, data_dir=data)).start()
    try:
        assert again.store.num_steps == 40
        # the 30 steps past min_size were trained on at 1 window per step before the restart
        assert again.limiter.samples == 30
        assert _served(again, 2, 50) == 4  # the tolerance of 8 windows, not 30 + 8
    finally:
        again.close()
