"""Replay test data: episodes whose every field encodes (episode, frame position).

Frame p of episode e has rgb pixels [e % 256, e // 256, p % 256, p // 256, ...], wrench
[e, p, 0, 0, 0, 0], contact p % 2. The step that produced frame p carries action [e, p-1, 0..]
(the frame it was taken at), reward p. So a sampled window can be checked from its values alone.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

IMAGE = (3, 2, 2)  # tiny frames keep the property tests fast; one test uses 84x84


def frame_rgb(e: int, positions: np.ndarray, image=IMAGE) -> np.ndarray:
    positions = np.asarray(positions)
    rgb = np.zeros((len(positions), int(np.prod(image))), dtype=np.uint8)
    rgb[:, 0] = e % 256
    rgb[:, 1] = e // 256
    rgb[:, 2] = positions % 256
    rgb[:, 3] = positions // 256
    return rgb.reshape((len(positions), *image))


def decode_rgb(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(episode, position) arrays of shape rgb.shape[:-3]."""
    flat = rgb.reshape(*rgb.shape[:-3], -1).astype(np.int64)
    return flat[..., 0] + 256 * flat[..., 1], flat[..., 2] + 256 * flat[..., 3]


def begin(store, key, e: int, image=IMAGE) -> None:
    store.begin_episode(
        key, frame_rgb(e, [0], image)[0], np.array([e, 0, 0, 0, 0, 0], np.float32), False
    )


def append(store, key, e: int, p0: int, k: int, end: str | None = None, image=IMAGE) -> None:
    """Append frames p0..p0+k-1 of episode e; end in (None, 'terminated', 'truncated')."""
    pos = np.arange(p0, p0 + k)
    wrench = np.zeros((k, 6), np.float32)
    wrench[:, 0] = e
    wrench[:, 1] = pos
    action = np.zeros((k, store.action_dim), np.float32)
    action[:, 0] = e
    action[:, 1] = pos - 1
    term = np.zeros(k, bool)
    trunc = np.zeros(k, bool)
    if end == "terminated":
        term[-1] = True
    elif end == "truncated":
        trunc[-1] = True
    store.append(
        key, frame_rgb(e, pos, image), wrench, pos % 2, action, pos.astype(np.float32),
        term, trunc,
    )


def write_episode(store, key, e: int, steps: int, chunk: int = 5, end="terminated") -> None:
    begin(store, key, e)
    p = 1
    while p <= steps:
        k = min(chunk, steps - p + 1)
        append(store, key, e, p, k, end if p + k - 1 == steps else None)
        p += k


def window_positions_ok(p: np.ndarray, seq_len: int) -> bool:
    """Frame positions (B, S+1) of windows: consecutive, ending after the reset frame, with the
    reset frame (position 0) repeated before the episode's start."""
    expected = np.maximum(p[:, -1:] - seq_len + np.arange(seq_len + 1), 0)
    return bool((p[:, -1] >= 1).all() and (p == expected).all())


def check_window_batch(batch: dict, seq_len: int, action_dim: int, ends: dict) -> None:
    """Every window: frames consecutive (the reset frame repeated before an episode's start),
    from one episode, and step data aligned with them (zero for the padded steps).

    ends: episode -> (last position, 'terminated'/'truncated'/None) of what was written.
    """
    b = batch["rgb"].shape[0]
    assert batch["rgb"].shape[1] == seq_len + 1
    assert batch["action"].shape == (b, seq_len, action_dim)
    e, p = decode_rgb(batch["rgb"])
    assert (e == e[:, :1]).all(), "a window crosses an episode boundary"
    assert window_positions_ok(p, seq_len), "frames are not consecutive"
    real = p[:, 1:] != p[:, :-1]  # steps inside the episode; the others are padding
    for i in range(b):
        last, how = ends[int(e[i, 0])]
        assert p[i, -1] <= last
    np.testing.assert_array_equal(batch["wrench"][..., 0], e)
    np.testing.assert_array_equal(batch["wrench"][..., 1], p)
    np.testing.assert_array_equal(batch["contact"], p % 2)
    np.testing.assert_array_equal(batch["action"][..., 0], np.where(real, e[:, :-1], 0))
    np.testing.assert_array_equal(batch["action"][..., 1], np.where(real, p[:, :-1], 0))
    assert (batch["action"][~real] == 0).all()
    np.testing.assert_array_equal(batch["reward"], np.where(real, p[:, 1:], 0))
    expect_done = np.zeros_like(batch["done"])
    for i in range(b):
        last, how = ends[int(e[i, 0])]
        if how == "terminated":
            expect_done[i] = real[i] & (p[i, 1:] == last)
    np.testing.assert_array_equal(batch["done"], expect_done)


@pytest.fixture(scope="session")
def rt() -> types.SimpleNamespace:
    """The helpers above, for the replay tests."""
    return types.SimpleNamespace(
        IMAGE=IMAGE, frame_rgb=frame_rgb, decode_rgb=decode_rgb, begin=begin, append=append,
        write_episode=write_episode, check_window_batch=check_window_batch,
        window_positions_ok=window_positions_ok,
    )
