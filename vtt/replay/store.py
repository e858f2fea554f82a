"""Sequence store: episodes of (rgb, wrench, contact) frames kept once, in preallocated rings.

The replay reassembles actor chunks into episodes here and the window sampler reads S+1-frame
windows out of it. Invariants (see docs/REPLAY.md):

- Every frame is stored once, in a ring of ``capacity_steps + frame_reserve`` slots (the
  reserve holds the reset frames, one per resident episode). Step data (the action that led to
  a frame, the reward received for it, whether the env terminated) lives in the slot of the
  frame the step produced, so one slot index reaches everything a window needs.
- At most ``capacity_steps`` steps are resident. Space is made by evicting whole episodes,
  oldest begun first (FIFO), including an unfinished one when it is the oldest; later appends
  to an evicted episode raise :class:`UnknownEpisode`.
- A window is S+1 frames of one episode ending at one of its frames 1..T, named by the slot
  of its last frame, so every step is the last transition of exactly one window. Windows
  that end before frame S are padded the way SLAC pads an episode's start (and the actor's
  `Policy` pads its history): the reset frame repeated, with zero action, reward and done
  for the padded steps (the reset frame's slot holds zero step data). Unfinished episodes
  give the windows they have completed.
- The slots of every valid window are precomputed (``_window[end]``, S+1 slot indices) and the
  valid window ends are kept in a flat array, so sampling B windows is O(B) fancy indexing.

The store is thread-safe: every public method holds ``store.lock`` (an RLock), which the
sampler also holds while it gathers a batch.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np

from vtt.spec import IMAGE_SHAPE, WRENCH_DIM, batch_shapes

_TOMBSTONES = 4096  # evicted episode keys remembered for clearer errors


class UnknownEpisode(ValueError):
    """An append named an episode the store does not hold (never begun, or evicted)."""


class NotEnoughData(RuntimeError):
    """The store does not hold enough complete windows for the request (yet)."""


@dataclass
class _Episode:
    key: Hashable
    uid: int
    slots: np.ndarray = field(default_factory=lambda: np.empty(256, dtype=np.int64))
    length: int = 0  # frames stored; steps = length - 1
    finished: bool = False

    def push(self, new_slots: np.ndarray) -> None:
        need = self.length + len(new_slots)
        if need > len(self.slots):
            grown = np.empty(max(need, 2 * len(self.slots)), dtype=np.int64)
            grown[: self.length] = self.slots[: self.length]
            self.slots = grown
        self.slots[self.length : need] = new_slots
        self.length = need


class SequenceStore:
    """Episodes of frames and steps in preallocated ring arrays, with an index of windows.

    Args:
        capacity_steps: most steps resident at once (the memory bound).
        action_dim: A, the action size of the task.
        seq_len: S; windows hold S+1 frames and S steps.
        image_shape: shape of one rgb frame (uint8).
        frame_reserve: extra frame slots beyond ``capacity_steps`` for the reset frames;
            default ``max(64, capacity_steps // 16)`` (enough for episodes of 16+ steps on
            average; with shorter episodes the frame ring, not the step count, binds first).
    """

    def __init__(
        self,
        capacity_steps: int,
        action_dim: int,
        seq_len: int = 8,
        image_shape: tuple[int, ...] = IMAGE_SHAPE,
        frame_reserve: int | None = None,
    ) -> None:
        if int(seq_len) < 1:
            raise ValueError(f"seq_len must be >= 1, got {seq_len}")
        if int(capacity_steps) < int(seq_len):
            raise ValueError(
                f"capacity_steps must be >= seq_len ({seq_len}), got {capacity_steps}"
            )
        if int(action_dim) < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        image_shape = tuple(int(d) for d in image_shape)
        if not image_shape or min(image_shape) < 1:
            raise ValueError(f"image_shape must be positive dims, got {image_shape}")
        if frame_reserve is None:
            frame_reserve = max(64, int(capacity_steps) // 16)
        if int(frame_reserve) < 1:
            raise ValueError(f"frame_reserve must be >= 1, got {frame_reserve}")

        self.capacity_steps = int(capacity_steps)
        self.action_dim = int(action_dim)
        self.seq_len = int(seq_len)
        self.image_shape = image_shape
        self.capacity_frames = self.capacity_steps + int(frame_reserve)
        self.lock = threading.RLock()

        f, s = self.capacity_frames, self.seq_len
        # np.zeros maps pages lazily: resident memory grows as the ring fills.
        self._rgb = np.zeros((f, *image_shape), dtype=np.uint8)
        self._wrench = np.zeros((f, WRENCH_DIM), dtype=np.float32)
        self._contact = np.zeros(f, dtype=np.float32)
        self._action = np.zeros((f, self.action_dim), dtype=np.float32)  # action leading here
        self._reward = np.zeros(f, dtype=np.float32)  # reward for that action
        self._done = np.zeros(f, dtype=np.float32)  # env terminated after that action
        self._owner = np.full(f, -1, dtype=np.int64)  # episode uid, -1 = free slot
        self._pos = np.zeros(f, dtype=np.int64)  # frame index within its episode
        self._window = np.zeros((f, s + 1), dtype=np.int64)  # slots of the window ending here
        self._valid = np.zeros(f, dtype=np.int64)  # valid window ends, [0, _n_valid)
        self._valid_at = np.full(f, -1, dtype=np.int64)  # slot -> index in _valid, or -1
        self._n_valid = 0
        self._head = 0  # next ring slot to write
        # windows held by each resident episode, at uid % capacity_frames: resident uids are
        # always one contiguous range (episodes leave in begin order), never more than the
        # frame slots, so the ring never folds two resident episodes onto one entry
        self._ep_windows = np.zeros(f, dtype=np.int64)
        self._row_step = np.arange(s + 1)

        self._episodes: OrderedDict[int, _Episode] = OrderedDict()  # begin order
        self._by_key: dict[Hashable, _Episode] = {}
        self._evicted: OrderedDict[Hashable, None] = OrderedDict()
        self._next_uid = 0
        self._num_steps = 0
        self._episodes_with_windows = 0
        self.steps_inserted = 0  # total ever
        self.episodes_evicted = 0  # total ever

    # ----------------------------------------------------------------- properties
    @property
    def num_steps(self) -> int:
        """Steps resident now (<= capacity_steps)."""
        return self._num_steps

    @property
    def num_episodes(self) -> int:
        """Episodes resident now, finished or still being written."""
        return len(self._episodes)

    @property
    def num_windows(self) -> int:
        """Valid S+1-frame windows resident now (what the sampler draws from)."""
        return self._n_valid

    @property
    def num_episodes_with_windows(self) -> int:
        return self._episodes_with_windows

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated arrays (the store's whole memory bound)."""
        arrays = (
            self._rgb, self._wrench, self._contact, self._action, self._reward, self._done,
            self._owner, self._pos, self._window, self._valid, self._valid_at,
        )
        return int(sum(a.nbytes for a in arrays))

    def episode_length(self, key: Hashable) -> int | None:
        """Steps stored so far for episode ``key``, or None if the store does not hold it."""
        with self.lock:
            ep = self._by_key.get(key)
            return None if ep is None else ep.length - 1

    def episode_finished(self, key: Hashable) -> bool | None:
        """Whether episode ``key`` has ended (terminated/truncated), None if not held."""
        with self.lock:
            ep = self._by_key.get(key)
            return None if ep is None else ep.finished

    def was_evicted(self, key: Hashable) -> bool:
        """True if ``key`` was evicted recently (the last few thousand evictions)."""
        with self.lock:
            return key in self._evicted

    # ----------------------------------------------------------------- writing
    def begin_episode(
        self, key: Hashable, rgb0: np.ndarray, wrench0: np.ndarray, contact0
    ) -> None:
        """Start episode ``key`` with its reset observation o_0."""
        _check_key(key)
        rgb0 = _check_array("rgb0", rgb0, np.uint8, self.image_shape)
        wrench0 = _check_array("wrench0", wrench0, np.float32, (WRENCH_DIM,))
        contact0 = _check_flags("contact0", contact0, ())
        with self.lock:
            if key in self._by_key:
                raise ValueError(f"episode {key!r} already begun (duplicate reset observation)")
            slots = self._make_room(1, 0)
            slot = int(slots[0])
            ep = _Episode(key=key, uid=self._next_uid)
            self._next_uid += 1
            self._rgb[slot] = rgb0
            self._wrench[slot] = wrench0
            self._contact[slot] = contact0
            self._action[slot] = 0.0
            self._reward[slot] = 0.0
            self._done[slot] = 0.0
            self._owner[slot] = ep.uid
            self._pos[slot] = 0
            ep.push(slots)
            self._episodes[ep.uid] = ep
            self._ep_windows[ep.uid % self.capacity_frames] = 0
            self._by_key[key] = ep
            self._evicted.pop(key, None)

    def append(
        self,
        key: Hashable,
        rgb: np.ndarray,
        wrench: np.ndarray,
        contact,
        action: np.ndarray,
        reward,
        terminated,
        truncated,
    ) -> None:
        """Append K consecutive steps to episode ``key``.

        Step k carries the action a taken at the previous frame, the reward for it, whether the
        env then terminated/truncated, and the resulting frame (rgb[k], wrench[k], contact[k]).
        Only the last step of a chunk may end the episode; after that, appends raise.
        """
        rgb = np.asarray(rgb)
        if rgb.ndim != 1 + len(self.image_shape):
            raise ValueError(
                f"rgb must have shape (K, {', '.join(map(str, self.image_shape))}), "
                f"got {rgb.shape}"
            )
        k = rgb.shape[0]
        if k < 1:
            raise ValueError("append needs at least one step (K >= 1)")
        if k > self.capacity_steps:
            raise ValueError(f"chunk of {k} steps exceeds capacity_steps={self.capacity_steps}")
        rgb = _check_array("rgb", rgb, np.uint8, (k, *self.image_shape))
        wrench = _check_array("wrench", wrench, np.float32, (k, WRENCH_DIM))
        action = _check_array("action", action, np.float32, (k, self.action_dim))
        reward = _check_real("reward", reward, (k,))
        contact = _check_flags("contact", contact, (k,))
        terminated = _check_flags("terminated", terminated, (k,))
        truncated = _check_flags("truncated", truncated, (k,))
        ends = (terminated > 0) | (truncated > 0)
        if ends[:-1].any():
            raise ValueError(
                "only the last step of a chunk may be terminated or truncated "
                f"(step {int(np.flatnonzero(ends)[0])} of {k} ends the episode)"
            )
        with self.lock:
            ep = self._lookup(key)
            if ep.finished:
                raise ValueError(f"episode {key!r} already ended; cannot append more steps")
            slots = self._make_room(k, k)
            if ep.uid not in self._episodes:
                raise UnknownEpisode(
                    f"episode {key!r} was evicted to make room for its own steps: "
                    f"it is longer than the store (capacity_steps={self.capacity_steps})"
                )
            p0 = ep.length
            self._rgb[slots] = rgb
            self._wrench[slots] = wrench
            self._contact[slots] = contact
            self._action[slots] = action
            self._reward[slots] = reward
            self._done[slots] = terminated
            self._owner[slots] = ep.uid
            self._pos[slots] = np.arange(p0, p0 + k)
            ep.push(slots)
            ep.finished = bool(ends[-1])
            self._num_steps += k
            self.steps_inserted += k
            self._index_windows(ep, p0)

    # ----------------------------------------------------------------- internals
    def _lookup(self, key: Hashable) -> _Episode:
        ep = self._by_key.get(key)
        if ep is None:
            if key in self._evicted:
                raise UnknownEpisode(f"episode {key!r} was evicted (oldest data, FIFO)")
            raise UnknownEpisode(f"episode {key!r} was never begun (no reset observation)")
        return ep

    def _make_room(self, n_frames: int, n_steps: int) -> np.ndarray:
        """Evict oldest episodes until n_steps fit and the next n_frames ring slots are free."""
        while self._num_steps + n_steps > self.capacity_steps:
            self._evict_oldest()
        slots = (self._head + np.arange(n_frames, dtype=np.int64)) % self.capacity_frames
        # A live slot at the write head always belongs to the oldest episode: slots are
        # written in order and episodes leave in begin order.
        while (self._owner[slots] >= 0).any():
            self._evict_oldest()
        self._head = int((self._head + n_frames) % self.capacity_frames)
        return slots

    def _evict_oldest(self) -> None:
        _, ep = self._episodes.popitem(last=False)
        slots = ep.slots[: ep.length]
        self._owner[slots] = -1
        if ep.length > 1:
            self._remove_windows(slots[1:])
            self._episodes_with_windows -= 1
        self._ep_windows[ep.uid % self.capacity_frames] = 0
        self._num_steps -= ep.length - 1
        del self._by_key[ep.key]
        self._evicted[ep.key] = None
        if len(self._evicted) > _TOMBSTONES:
            self._evicted.popitem(last=False)
        self.episodes_evicted += 1

    def _index_windows(self, ep: _Episode, p0: int) -> None:
        """Register the windows ending at the frames just appended (positions p0..)."""
        s = self.seq_len
        first = max(1, p0)
        last = ep.length - 1
        if last < first:
            return
        if first == 1:  # this append gave the episode its first window
            self._episodes_with_windows += 1
        slots = ep.slots[: ep.length]
        lo = first - s  # position of the first frame of the first new window (< 0: padding)
        padded = np.concatenate([np.full(max(0, -lo), slots[0]), slots[max(0, lo) : last + 1]])
        # row i is padded[i : i + s + 1] (cheaper than sliding_window_view for a few rows)
        rows = padded[np.arange(len(padded) - s)[:, None] + self._row_step]
        ends = slots[first : last + 1]
        self._window[ends] = rows
        n = self._n_valid
        m = len(ends)
        self._valid[n : n + m] = ends
        self._valid_at[ends] = np.arange(n, n + m)
        self._n_valid = n + m
        self._ep_windows[ep.uid % self.capacity_frames] += m

    def _remove_windows(self, ends: np.ndarray) -> None:
        """Remove window ends from the flat valid array, filling holes from its tail."""
        m = len(ends)
        n = self._n_valid
        at = self._valid_at[ends]
        self._valid_at[ends] = -1
        new_n = n - m
        holes = at[at < new_n]
        tail = self._valid[new_n:n]
        movers = tail[self._valid_at[tail] >= 0]
        self._valid[holes] = movers
        self._valid_at[movers] = holes
        self._n_valid = new_n

    # ----------------------------------------------------------------- reading (sampler)
    def _draw_ends(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n window ends, each valid window equally likely (with replacement)."""
        if self._n_valid == 0:
            raise NotEnoughData(
                f"no window stored yet (an episode needs one step after its reset) "
                f"({self.num_episodes} episodes, {self.num_steps} steps)"
            )
        return self._valid[rng.integers(0, self._n_valid, size=n)]

    def batch_shapes(self, batch_size: int) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """(shape, dtype) of each array of a batch of ``batch_size`` windows."""
        return batch_shapes(batch_size, self.seq_len, self.action_dim, self.image_shape)

    def _gather(
        self, ends: np.ndarray, tactile_ends: np.ndarray | None = None, out: dict | None = None
    ) -> dict:
        """The batch contract for windows ending at ``ends`` (wrench/contact from
        ``tactile_ends`` when given), into fresh arrays or into ``out``'s."""
        w = self._window[ends]
        wt = w if tactile_ends is None else self._window[tactile_ends]
        step = w[:, 1:]  # step data lives with the frame it produced
        sources = {
            "rgb": (self._rgb, w), "wrench": (self._wrench, wt), "contact": (self._contact, wt),
            "action": (self._action, step), "reward": (self._reward, step),
            "done": (self._done, step),
        }
        if out is None:
            return {k: np.take(src, idx, axis=0) for k, (src, idx) in sources.items()}
        shapes = self.batch_shapes(len(ends))
        for k, (shape, dtype) in shapes.items():
            arr = out.get(k) if isinstance(out, dict) else None
            if (
                not isinstance(arr, np.ndarray) or arr.shape != shape or arr.dtype != dtype
                or not arr.flags.c_contiguous or not arr.flags.writeable
            ):
                raise ValueError(
                    f"out[{k!r}] must be a writeable C-contiguous {dtype.name} array of "
                    f"shape {shape}"
                )
        for k, (src, idx) in sources.items():
            # mode="clip" gathers straight into out (indices are valid by construction);
            # the default mode="raise" would go through a temporary buffer.
            np.take(src, idx, axis=0, out=out[k], mode="clip")
        return out

    def _window_meta(self, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(episode uid, position of the last frame) of windows ending at ``ends``."""
        return self._owner[ends], self._pos[ends]

    def _valid_ends(self) -> np.ndarray:
        return self._valid[: self._n_valid]

    def _episode_windows(self) -> tuple[int, np.ndarray]:
        """(uid of the oldest resident episode, windows of each resident episode in begin
        order): entry i is episode uid lo + i."""
        if not self._episodes:
            return self._next_uid, np.zeros(0, dtype=np.int64)
        lo = next(iter(self._episodes))
        idx = np.arange(lo, self._next_uid, dtype=np.int64) % self.capacity_frames
        return lo, self._ep_windows[idx]

    def _window_ends_at(self, uids: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """Slots of the windows ending at frame `positions[i]` (1..T) of episode `uids[i]`:
        one vectorised lookup per distinct episode (at most len(uids) of them)."""
        n = len(uids)
        if n == 0:
            return np.empty(0, dtype=np.int64)
        order = np.argsort(uids, kind="stable")
        su, sp = uids[order], positions[order]
        cuts = (np.flatnonzero(su[1:] != su[:-1]) + 1).tolist()
        found = np.empty(n, dtype=np.int64)
        eps = self._episodes
        for a, b in zip([0, *cuts], [*cuts, n], strict=True):
            found[a:b] = eps[int(su[a])].slots[sp[a:b]]
        out = np.empty(n, dtype=np.int64)
        out[order] = found
        return out


# --------------------------------------------------------------------- validation
def _check_key(key: Hashable) -> None:
    try:
        hash(key)
    except TypeError as exc:
        raise ValueError(f"episode key must be hashable, got {type(key).__name__}") from exc


def _check_array(name: str, value, dtype, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype != dtype:
        raise ValueError(f"{name} must be {np.dtype(dtype).name}, got {arr.dtype}")
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ValueError(f"{name} has NaN or inf values")
    return arr


def _check_real(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{name} must be real numbers, got dtype {arr.dtype}")
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {arr.shape}")
    arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has NaN or inf values")
    return arr


def _check_flags(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """A 0/1 flag array (bool, integer or float dtype) as float32."""
    arr = _check_real(name, value, shape)
    if not ((arr == 0.0) | (arr == 1.0)).all():  # (np.isin costs ~50 us on 16 values)
        raise ValueError(f"{name} must be 0/1 (or bool) values")
    return arr
