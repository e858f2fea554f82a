"""Window sampler: training batches of S+1-frame windows from a SequenceStore.

``sample(B)`` draws B windows uniformly over all valid windows (each valid window end equally
likely, with replacement). ``sample_misaligned(B)`` draws B (vision, tactile) pairs for the
VTT alignment loss: rgb, action, reward and done from one window, wrench and contact from
another window that shares no frame with it (from another episode whenever two or more
episodes have windows, otherwise ending more than S frames apart in the same episode; in
that one-episode case a vision window with no disjoint partner at all is redrawn), drawn
exactly uniformly among the admissible partners with a fixed number of random draws
(no rejection loop). A store that cannot supply any pair raises NotEnoughData saying why.

Both return the batch contract (numpy arrays, fresh copies):
  rgb uint8 (B,S+1,*image), wrench float32 (B,S+1,6), contact float32 (B,S+1),
  action float32 (B,S,A), reward float32 (B,S), done float32 (B,S).
"""

from __future__ import annotations

import numpy as np

from vtt.replay.store import NotEnoughData, SequenceStore


class WindowSampler:
    """Uniform window sampler over a store (thread-safe: it holds ``store.lock``)."""

    def __init__(self, store: SequenceStore, seq_len: int | None = None, seed=None) -> None:
        if seq_len is not None and int(seq_len) != store.seq_len:
            raise ValueError(
                f"seq_len {seq_len} differs from the store's seq_len {store.seq_len}"
            )
        self.store = store
        self.seq_len = store.seq_len
        self.rng = np.random.default_rng(seed)

    def sample(self, batch_size: int, out: dict | None = None) -> dict[str, np.ndarray]:
        """B windows, uniform over valid windows.

        ``out``: optional dict of preallocated arrays (see ``empty_batch``) filled in place and
        returned; reusing buffers avoids page-faulting a fresh 49 MB rgb array per batch.
        """
        _check_batch(batch_size)
        with self.store.lock:
            ends = self.store._draw_ends(self.rng, batch_size)
            return self.store._gather(ends, out=out)

    def sample_misaligned(
        self, batch_size: int, out: dict | None = None
    ) -> dict[str, np.ndarray]:
        """B misaligned pairs: vision of one window, wrench+contact of a disjoint window."""
        _check_batch(batch_size)
        store = self.store
        with store.lock:
            vision = store._draw_ends(self.rng, batch_size)
            tactile = self._disjoint_partners(vision)
            return store._gather(vision, tactile_ends=tactile, out=out)

    def empty_batch(self, batch_size: int) -> dict[str, np.ndarray]:
        """Uninitialised arrays of the batch contract, for ``sample(..., out=...)``."""
        _check_batch(batch_size)
        return {
            k: np.empty(shape, dtype)
            for k, (shape, dtype) in self.store.batch_shapes(batch_size).items()
        }

    # ------------------------------------------------------------------ internals
    def _disjoint_partners(self, vision: np.ndarray) -> np.ndarray:
        """A tactile window for each vision window, sharing no frame with it, drawn exactly
        uniformly among its admissible partners in O(B) draws (no rejection): with two or more
        episodes holding windows, an index into the windows of every OTHER episode (the
        vision window's own episode cut out of the running count), mapped to (episode,
        position) by a binary search over the per-episode window counts. With one, a
        position more than S away in that episode; a vision window with no such partner is
        redrawn among those that have one (so vision is uniform over those). Changes
        ``vision`` in place only then."""
        store, s, rng = self.store, self.seq_len, self.rng
        uid_v, pos_v = store._window_meta(vision)
        if store.num_episodes_with_windows >= 2:
            lo, counts = store._episode_windows()
            cum = np.cumsum(counts)  # windows of episodes lo..lo+i, inclusive
            start = cum - counts
            own = uid_v - lo
            c_u, s_u = counts[own], start[own]
            r = rng.integers(0, cum[-1] - c_u)  # an index among the other episodes' windows
            r = r + c_u * (r >= s_u)  # ... skipping the vision window's own episode
            row = np.searchsorted(cum, r, side="right")
            return store._window_ends_at(lo + row, 1 + (r - start[row]))
        # one episode holds every window: positions 1..T; a partner lies more than S away
        uid = int(uid_v[0])
        t = int(store._ep_windows[uid % store.capacity_frames])
        side = t - s - 1  # windows at 1..T-S-1 have partners above, at S+2..T below
        if side < 1:
            raise NotEnoughData(
                "misaligned pairs need two windows that share no frame: the store holds one "
                f"episode with windows ({t} steps; it needs at least {s + 2}, or a second "
                "episode)"
            )
        left = np.maximum(0, pos_v - s - 1)
        right = np.maximum(0, t - pos_v - s)
        lonely = (left + right) == 0
        if lonely.any():  # only when T < 2S+2: eligible positions are [1, side] + [S+2, T]
            r = rng.integers(0, 2 * side, size=int(lonely.sum()))
            pos_v = pos_v.copy()
            pos_v[lonely] = np.where(r < side, 1 + r, s + 2 + (r - side))
            vision[lonely] = store._window_ends_at(np.full(len(r), uid), pos_v[lonely])
            left = np.maximum(0, pos_v - s - 1)
            right = np.maximum(0, t - pos_v - s)
        r = rng.integers(0, left + right)
        pos_t = np.where(r < left, 1 + r, pos_v + s + 1 + (r - left))
        return store._window_ends_at(np.full(len(vision), uid), pos_t)


def _check_batch(batch_size: int) -> None:
    if isinstance(batch_size, bool) or not isinstance(batch_size, int | np.integer):
        raise ValueError(f"batch_size must be an int, got {type(batch_size).__name__}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
