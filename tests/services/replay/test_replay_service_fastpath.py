"""The replay's batch fast path (gather into the encoded message, pooled buffers, shared
memory): batches fetched over real Zenoh equal the sampler's output for the same windows,
stay valid across buffer reuse and concurrent requests, with or without shared memory."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest
import zenoh
from replay_probe import RUN

from proto import StepChunk
from services.replay.client import ReplayClient, keep_large_allocations
from services.replay.serving import BufferPool, PayloadMaker
from vtt.replay import SequenceStore, WindowSampler

S, A, T = 8, 3, 20  # window steps, action dim, steps per episode


def episode_chunks(actor: str, ep: int, seq0: int, chunk_steps: int = 8) -> list[StepChunk]:
    """One episode whose every frame says in its pixels which (episode, position) it is."""

    def frames(pos: np.ndarray) -> np.ndarray:
        rgb = np.empty((len(pos), 3, 84, 84), np.uint8)
        rgb[:, 0] = ep
        rgb[:, 1] = (pos % 256)[:, None, None]
        rgb[:, 2] = (pos // 256)[:, None, None]
        return rgb

    def wrench(pos: np.ndarray) -> np.ndarray:
        w = np.zeros((len(pos), 6), np.float32)
        w[:, 0], w[:, 1] = ep, pos
        return w

    out, t = [], 0
    while t < T:
        k = min(chunk_steps, T - t)
        pos = np.arange(t + 1, t + k + 1)
        end = np.zeros(k, bool)
        end[-1] = t + k == T
        c = StepChunk(
            run=RUN,
            actor_id=actor,
            episode_id=ep,
            chunk_seq=seq0 + len(out),
            first_step=t,
            policy_version=0,
            task="reach",
            rgb=frames(pos),
            wrench=wrench(pos),
            contact=pos % 3 == 0,
            action=np.stack([np.full(k, ep / 100), pos / 1000, np.full(k, 0.5)], 1).astype(
                np.float32
            ),
            reward=pos.astype(np.float32),
            terminated=end & (ep % 2 == 0),  # even episodes terminate, odd ones truncate
            truncated=end & (ep % 2 == 1),
        )
        if t == 0:
            c.rgb0, c.wrench0, c.contact0 = frames(np.array([0]))[0], wrench(np.array([0]))[0], True
        out.append(c)
        t += k
    return out


def fill(probe, episodes: int = 6) -> list[StepChunk]:
    chunks = []
    for ep in range(episodes):
        chunks += episode_chunks(probe.actor_id, ep, len(chunks))
    for c in chunks:  # one at a time: the replay stores them in this order
        assert probe.send_until_acked(c).status == "stored"
    return chunks


def reference_sampler(srv, chunks: list[StepChunk]) -> WindowSampler:
    """A store and sampler built like the replay's, from the same chunks in the same order."""
    cfg = srv.cfg
    store = SequenceStore(cfg.capacity_steps, A, cfg.seq_len, tuple(cfg.limits.image_shape))
    for c in chunks:
        key = (c.actor_id, c.episode_id)
        if c.first_step == 0:
            store.begin_episode(key, c.rgb0, c.wrench0, c.contact0)
        store.append(key, c.rgb, c.wrench, c.contact, c.action, c.reward, c.terminated, c.truncated)
    return WindowSampler(store, cfg.seq_len, cfg.seed)


def frame_ids(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(episode, position) of every frame of a (B, S+1, 3, 84, 84) batch; checks uniformity."""
    flat = rgb.reshape(*rgb.shape[:3], -1)
    assert (flat == flat[..., :1]).all(), "a frame is not the uniform frame it was stored as"
    return flat[:, :, 0, 0].astype(int), flat[:, :, 1, 0] + 256 * flat[:, :, 2, 0].astype(int)


def padded_consecutive(pos: np.ndarray) -> bool:
    """Window positions end after the reset frame, consecutive, the reset frame repeated
    before the episode's start (as SLAC pads it)."""
    expected = np.maximum(pos[:, -1:] - S + np.arange(S + 1), 0)
    return bool((pos[:, -1] >= 1).all() and (pos == expected).all())


def check_consistent(batch: dict[str, np.ndarray], kind: str, b: int) -> None:
    assert batch["rgb"].shape == (b, S + 1, 3, 84, 84) and batch["action"].shape == (b, S, A)
    ep, pos = frame_ids(batch["rgb"])
    assert (ep == ep[:, :1]).all(), "a window crosses episodes"
    assert padded_consecutive(pos), "a window's frames are not consecutive"
    nxt = pos[:, 1:]
    real = nxt != pos[:, :-1]  # steps inside the episode; the others pad its start with zeros
    np.testing.assert_array_equal(
        batch["action"][:, :, 0],
        np.where(real, np.broadcast_to(ep[:, :1] / 100, nxt.shape), 0).astype(np.float32),
    )
    np.testing.assert_array_equal(batch["action"][:, :, 1],
                                  np.where(real, nxt / 1000, 0).astype(np.float32))
    np.testing.assert_array_equal(batch["reward"], np.where(real, nxt, 0).astype(np.float32))
    done = real & (nxt == T) & (ep[:, 1:] % 2 == 0)
    np.testing.assert_array_equal(batch["done"], done.astype(np.float32))
    w_ep, w_pos = batch["wrench"][:, :, 0].astype(int), batch["wrench"][:, :, 1].astype(int)
    assert (w_ep == w_ep[:, :1]).all() and padded_consecutive(w_pos)
    np.testing.assert_array_equal(batch["contact"], (w_pos % 3 == 0).astype(np.float32))
    if kind == "misaligned":
        assert (w_ep[:, 0] != ep[:, 0]).all(), "tactile window from the vision window's episode"
    else:
        np.testing.assert_array_equal(w_ep, ep)
        np.testing.assert_array_equal(w_pos, pos)


@pytest.mark.parametrize("shm_pool_bytes", [256 << 20, 0], ids=["shm", "plain"])
def test_batches_equal_the_samplers_for_the_same_windows(
    make_replay, probe, sessions, shm_pool_bytes
):
    srv = make_replay(shm_pool_bytes=shm_pool_bytes)
    chunks = fill(probe)
    ref = reference_sampler(srv, chunks)
    client = ReplayClient(sessions[1], RUN, slack_s=10.0)
    plan = [("sac", 16), ("model", 3), ("misaligned", 16), ("sac", 16), ("model", 32)] * 5
    kept, kept_copy = None, None
    for i, (kind, b) in enumerate(plan):
        got = client.sample(kind, b, timeout=5.0)
        want = ref.sample_misaligned(b) if kind == "misaligned" else ref.sample(b)
        for k, v in want.items():
            np.testing.assert_array_equal(got[k], v, err_msg=f"request {i} ({kind}, {b}): {k}")
            assert not got[k].flags.writeable
        check_consistent(got, kind, b)
        if i == 0:  # hold the first batch while the replay reuses its buffers
            kept, kept_copy = got, {k: v.copy() for k, v in got.items()}
    for k, v in kept_copy.items():
        np.testing.assert_array_equal(kept[k], v)
    st = srv.status_fields()
    assert st["batches_served"] == len(plan)
    if shm_pool_bytes == 0:
        assert st["batches_shm"] == 0
    else:  # the pool exists on this platform: every batch went through it
        assert st["batches_shm"] == len(plan), srv._payload.counts
    assert st["sample_gather_s"] > 0 and st["sample_payload_s"] > 0
    assert client.timing["batches"] == len(plan) and client.timing["copy"] > 0
    if sys.platform == "linux":  # glibc: the client asked malloc to keep large blocks
        assert keep_large_allocations()


def test_concurrent_requests_get_valid_batches(make_replay, probe, sessions):
    srv = make_replay(sample_threads=2)
    fill(probe)
    client = ReplayClient(sessions[1], RUN, slack_s=10.0)
    errors: list[BaseException] = []
    served = []

    def worker(i: int) -> None:
        try:
            for j in range(8):
                kind = ("sac", "model", "misaligned")[(i + j) % 3]
                b = (4, 16, 32)[(i * j) % 3]
                batch = client.sample(kind, b, timeout=5.0)
                check_consistent(batch, kind, b)
                served.append(batch)
        except BaseException as e:  # surfaced below
            errors.append(e)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors[0]
    assert len(served) == 32 and srv.status_fields()["batches_served"] == 32
    for batch in served[:4]:  # the earliest batches are still intact
        frame_ids(batch["rgb"])


def test_payload_falls_back_when_the_pool_is_full():
    maker = PayloadMaker(pool_bytes=1 << 20, min_bytes=1024)
    a = bytearray(np.random.default_rng(0).integers(0, 256, 600_000, dtype=np.uint8).tobytes())
    b = bytearray(reversed(a))
    za = maker.zbytes(a)  # held: its shared buffer stays taken
    zb = maker.zbytes(b)  # does not fit beside it: an ordinary ZBytes
    small = maker.zbytes(bytearray(b"tiny"))  # under min_bytes: ordinary
    assert za.to_bytes() == bytes(a) and zb.to_bytes() == bytes(b) and small.to_bytes() == b"tiny"
    assert za.as_shm() is not None and zb.as_shm() is None
    assert maker.counts == {"shm": 1, "plain": 2, "shm_full": 1}
    a[:] = bytes(len(a))  # the payload is a copy: reusing the buffer does not change it
    assert za.to_bytes() != bytes(a)
    del za
    zc = maker.zbytes(b)  # once the receiver dropped it, the pool has room again
    assert zc.as_shm() is not None and zc.to_bytes() == bytes(b)
    off = PayloadMaker(pool_bytes=0)
    assert off.zbytes(bytearray(b"x" * 2048)).as_shm() is None and off.counts["plain"] == 1
    assert isinstance(off.zbytes(bytearray(1)), zenoh.ZBytes)


def test_buffer_pool_reuses_exact_sizes():
    pool = BufferPool(keep=2)
    x = pool.take(100)
    pool.give(x)
    assert pool.take(100) is x and pool.take(100) is not x
    pool.give(x)
    pool.give(bytearray(5))
    pool.give(bytearray(6))  # over `keep`: the oldest idle one (x) is dropped
    assert pool.take(100) is not x and len(pool.take(5)) == 5


def test_pool_larger_than_shared_memory_is_refused():
    maker = PayloadMaker(pool_bytes=1 << 50)  # 1 PiB: more than any /dev/shm
    z = maker.zbytes(bytearray(b"y" * 100_000))
    assert z.as_shm() is None and z.to_bytes() == b"y" * 100_000
    assert maker.counts["plain"] == 1 and maker.counts["shm"] == 0
