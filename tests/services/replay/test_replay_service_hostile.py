"""Replay service against hostile input over real Zenoh: a chunk whose arrays break numpy
does not cost its neighbours anything, and a learner's prefetcher outlives a rogue reply."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import zenoh
from replay_probe import RUN

from proto import Batch, keys
from services.replay.client import Prefetcher, ReplayClient
from services.replay.synthetic import ChunkMaker

HUGE_EMPTY = [0, 2**31 - 1, 2**31 - 1, 2**31 - 1]


def counter(server, name, **labels) -> float:
    v = server.metrics.registry.get_sample_value(f"vtt_replay_{name}", labels or None)
    return 0.0 if v is None else v


def hostile(chunk, field="action") -> bytes:
    """`chunk` with `field` an empty array of huge dims (passes a naive length check)."""
    obj = msgpack.unpackb(chunk.encode(), raw=False)
    obj[field] = {"dtype": obj[field]["dtype"], "shape": HUGE_EMPTY, "data": b""}
    return msgpack.packb(obj, use_bin_type=True)


def test_a_chunk_that_breaks_numpy_costs_no_other_chunk(make_replay, probe):
    srv = make_replay()
    mk = ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=40)
    good = mk.episode_chunks()
    probe.send_until_acked(good[0])
    spare = ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=4)
    spare.seq = 10_000
    bad = [hostile(spare.chunk(900 + i, 0, 4), f) for i, f in
           enumerate(("action", "rgb", "reward", "contact"))]
    # a burst, so that hostile and valid chunks share ingest groups
    for i, c in enumerate(good[1:]):
        probe.send(c)
        if i % 2 == 0:
            probe.send(bad[(i // 2) % len(bad)])
    for c in good[1:]:
        ack = probe.wait_ack(c.chunk_seq, timeout=10.0)
        assert ack is not None and ack.status == "stored", (c.chunk_seq, ack)
    assert srv.store.num_steps == 40
    # the last hostile chunk went out after the last valid one: its rejection may come later
    deadline = time.monotonic() + 10.0
    while counter(srv, "rejected_total", reason="bad_shape") < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert counter(srv, "rejected_total", reason="bad_shape") == 5
    # nothing was left half-done: each valid chunk got exactly one ack
    assert all(len(probe.acks_for(c.chunk_seq)) == 1 for c in good[1:])


def test_prefetcher_survives_a_rogue_sample_reply(sessions):
    """A rogue queryable answers the first requests with a Batch whose arrays break numpy,
    then with valid batches: the prefetch thread must count the rogue replies and go on."""
    server_s, client_s = sessions
    b = ChunkMaker(RUN, "x").chunk(0, 0, 9)
    arrays = {
        "rgb": np.stack([b.rgb] * 2), "wrench": np.zeros((2, 9, 6), np.float32),
        "contact": np.zeros((2, 9), np.float32), "action": np.zeros((2, 8, 3), np.float32),
        "reward": np.zeros((2, 8), np.float32), "done": np.zeros((2, 8), np.float32),
    }
    answered = []

    def on_query(query: zenoh.Query) -> None:
        from proto import SampleRequest

        req = SampleRequest.decode(query.payload.to_bytes(), run=RUN)
        good = Batch.from_arrays(RUN, req.kind, arrays, req.request_id).encode()
        if len(answered) < 3:
            obj = msgpack.unpackb(good, raw=False)
            obj["done"] = {"dtype": "float32", "shape": [0, 2**31 - 1, 2**31 - 1], "data": b""}
            good = msgpack.packb(obj, use_bin_type=True)
        answered.append(1)
        query.reply(keys.sample(RUN), good)

    q = server_s.declare_queryable(keys.sample(RUN), on_query)
    time.sleep(0.3)
    pf = Prefetcher(ReplayClient(client_s, RUN, slack_s=2.0), "sac", 2, depth=1, timeout=1.0,
                    retry_s=0.05)
    try:
        batch = pf.get(timeout=15.0)
        assert batch["rgb"].shape == (2, 9, 3, 84, 84)
        assert pf.errors.get("bad_shape", 0) == 3
    finally:
        pf.close()
        q.undeclare()


# ---------------------------------------------------------------- the store's spec is configured
def test_replay_spec_comes_from_its_configuration():
    import pytest

    from services.replay.config import ReplayConfig

    assert ReplayConfig(task="door").action_dim == 5
    assert ReplayConfig(action_dim=7).action_dim == 7
    with pytest.raises(ValueError, match="task or the action_dim"):
        ReplayConfig()
    with pytest.raises(ValueError, match="differs"):
        ReplayConfig(task="reach", action_dim=4)
    with pytest.raises(ValueError, match="not a known task"):
        ReplayConfig(task="juggling")


def test_vtt_replay_needs_task_or_action_dim(capsys):
    from services.cli import main

    assert main(["replay", "--run", "x", "--duration", "0"]) == 2
    assert "--task or --action-dim" in capsys.readouterr().err


def test_first_chunk_does_not_set_the_action_dim(make_replay, probe):
    """A publisher whose first chunk has action dim 16 is refused; the task's dim-3 chunks that
    follow are stored (the first message to arrive used to set the store's dim)."""
    srv = make_replay(task="reach", action_dim=None)
    rogue = ChunkMaker(RUN, "a1", action_dim=16, chunk_steps=4, episode_steps=4)
    rogue.seq = 5000
    first = rogue.episode_chunks()[0]
    ack = probe.send_until_acked(first)
    assert ack.status == "rejected" and ack.reason == "store_error"
    other_task = ChunkMaker(RUN, "a1", action_dim=3, chunk_steps=4, episode_steps=4, task="door")
    other_task.seq = 6000
    ack = probe.send_until_acked(other_task.episode_chunks()[0])
    assert ack.status == "rejected" and ack.reason == "store_error"
    for c in ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=12).episode_chunks():
        assert probe.send_until_acked(c).status == "stored"
    assert srv.store.num_steps == 12 and srv.store.action_dim == 3
    assert counter(srv, "rejected_total", reason="store_error") == 2
    st = srv.status_fields()
    assert st["task"] == "reach" and st["action_dim"] == 3


# ---------------------------------------------------------------- waits hold nothing others need
def test_a_waiting_sample_request_blocks_no_other_and_a_hopeless_one_fails_fast(
    make_replay, probe, sessions
):
    """Limiter: spi 1, error buffer 100 (at most 200 windows per sample, ever). With 16 steps
    in, a 150-window request waits (it needs more inserts); a 1-window request meanwhile is
    served at once, and a 300-window request is refused at once, saying why."""
    import threading

    import pytest

    from services.replay.client import SampleError

    srv = make_replay(min_size=1, samples_per_insert=1.0, error_buffer=100.0)
    for c in ChunkMaker(RUN, "a1", chunk_steps=8, episode_steps=16).episode_chunks():
        probe.send_until_acked(c)
    client = ReplayClient(sessions[1], RUN, slack_s=5.0)
    client.sample("model", 1, timeout=5.0)  # the first batch also sets up the SHM pool
    big: dict = {}

    def ask_big():
        t = time.monotonic()
        try:
            client.sample("model", 150, timeout=3.0)
        except SampleError as e:
            big["reason"] = e.reason
        big["s"] = time.monotonic() - t

    th = threading.Thread(target=ask_big)
    th.start()
    time.sleep(0.5)  # the big request is waiting on the limiter now
    t = time.monotonic()
    assert client.sample("model", 1, timeout=1.0)["rgb"].shape[0] == 1
    assert time.monotonic() - t < 1.0, "a small request waited behind a big one"
    t = time.monotonic()
    with pytest.raises(SampleError) as e:
        client.sample("sac", 300, timeout=10.0)
    assert time.monotonic() - t < 1.5 and e.value.reason == "rate_limited"
    assert "can never be served" in e.value.detail
    th.join(15)
    assert big == {"reason": "rate_limited", "s": pytest.approx(3.0, abs=1.5)}
    assert srv.limiter.samples == 2  # only the served windows are recorded


# ---------------------------------------------------------------- the ingest queue is bounded in bytes
def test_oversized_refused_before_queueing_and_queue_bounded_in_bytes(make_replay, probe):
    """Inserts held by the limiter (spi 1, error buffer 8: a second 8-step chunk waits), the
    ingest thread is stuck on that chunk. Oversized junk is refused in the subscriber callback
    all the same (counted at once, never queued); valid chunks queue up to the byte bound
    (1 MiB here), the rest wait, then are counted busy and left unacked. Once the limiter lets
    go, the actor's resends of the unacked ones are stored: every chunk exactly once."""
    from proto import Limits

    mib = 1 << 20
    srv = make_replay(min_size=1, samples_per_insert=1.0, error_buffer=8.0,
                      limits=Limits(max_chunk_bytes=mib), ingest_queue_bytes=mib,
                      ingest_put_wait_s=0.3)
    mk = ChunkMaker(RUN, "a1", chunk_steps=8, episode_steps=8 * 14)
    chunks = mk.episode_chunks()
    size = len(chunks[1].encode())
    probe.send_until_acked(chunks[0])
    probe.send(chunks[1])  # held by the limiter
    deadline = time.monotonic() + 5
    while not srv.status_fields()["inserts_blocked"] and time.monotonic() < deadline:
        time.sleep(0.02)
    assert srv.status_fields()["inserts_blocked"]
    junk = bytes(3 * mib)
    for _ in range(5):
        probe.send(junk)
    deadline = time.monotonic() + 5
    while counter(srv, "rejected_total", reason="oversized") < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert counter(srv, "rejected_total", reason="oversized") == 5, "refused only after queueing"
    for c in chunks[2:]:
        probe.send(c)
    fits = mib // size
    deadline = time.monotonic() + 10
    while (counter(srv, "rejected_total", reason="busy") + len(srv._ingest_q) < len(chunks) - 2
           and time.monotonic() < deadline):
        time.sleep(0.05)
    assert srv._ingest_q.peak_bytes <= mib
    assert len(srv._ingest_q) == fits
    assert counter(srv, "rejected_total", reason="busy") == len(chunks) - 2 - fits
    srv.limiter.close()  # let every insert through
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        missing = [c for c in chunks if not any(a.status == "stored" for a in
                                                probe.acks_for(c.chunk_seq))]
        if not missing:
            break
        for c in missing[:4]:  # the actor's resends, oldest first
            probe.send(c)
        time.sleep(0.3)
    assert not missing, [c.chunk_seq for c in missing]
    assert srv.store.num_steps == 8 * 14 and srv.counts["stored"] == 14


# ---------------------------------------------------------------- no ack before the fsync
def test_duplicate_ack_waits_for_the_fsync_of_what_it_acknowledges(sessions, probe, tmp_path):
    """The disk fails one fsync (EIO) right after a chunk was logged: its `stored` ack is
    withheld (counted disk_error). The actor's resend must not be acked `duplicate` until
    the log has been fsynced again: a duplicate ack promises the chunk is durable too."""
    import errno

    from services.replay.config import ReplayConfig
    from services.replay.server import ReplayServer
    from vtt.replay import SegmentLog

    class FailingOnce(SegmentLog):
        """The real segment log on a disk whose next fsync fails once."""

        fail_next = False
        ok = 0

        def flush(self, sync: bool = True) -> None:
            if self.fail_next:
                self.fail_next = False
                raise OSError(errno.EIO, "injected fsync failure")
            super().flush(sync)
            self.ok += 1

    srv = ReplayServer(sessions[0], ReplayConfig(run=RUN, action_dim=3, capacity_steps=2000,
                                                 data_dir=str(tmp_path), sample_threads=1))
    srv.segment_log.close()
    srv.segment_log = FailingOnce(str(tmp_path))
    srv.start()
    try:
        first, second = ChunkMaker(RUN, "a1", chunk_steps=4, episode_steps=8).episode_chunks()
        probe.send_until_acked(first)
        srv.segment_log.fail_next = True
        ok_before = srv.segment_log.ok
        probe.send(second)
        deadline = time.monotonic() + 5
        while counter(srv, "rejected_total", reason="disk_error") < 1 and (
            time.monotonic() < deadline
        ):
            time.sleep(0.02)
        assert counter(srv, "rejected_total", reason="disk_error") == 1
        assert probe.wait_ack(second.chunk_seq, timeout=0.5) is None  # withheld
        probe.send(second)  # the actor's resend
        ack = probe.wait_ack(second.chunk_seq, timeout=5.0)
        assert ack is not None and ack.status == "duplicate"
        assert srv.segment_log.ok > ok_before, "duplicate acked before any fsync"
    finally:
        srv.close()
    # and the record is there after a restart
    again = ReplayServer(sessions[0], ReplayConfig(run=RUN, action_dim=3, capacity_steps=2000,
                                                   data_dir=str(tmp_path), sample_threads=1))
    again.start()
    try:
        assert again.store.num_steps == 8
    finally:
        again.close()
