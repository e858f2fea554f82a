"""Window sampler: training batches of S+1-frame windows from a SequenceStore.

``sample(B)`` draws B windows uniformly over all valid windows (each valid window end equally
likely, with replacement). ``sample_misaligned(B)`` draws B (vision, tactile) pairs for the
VTT alignment loss: rgb, action, reward and done from one window, wrench and contact from
another window that shares no frame with it (from another episode whenever two or more
episodes have windows, otherwise starting more than S frames apart in the same episode; in
that one-episode case a vision window with no disjoint partner at all is redrawn).

Both return the batch contract (numpy arrays, fresh copies):
  rgb uint8 (B,S+1,*image), wrench float32 (B,S+1,6), contact float32 (B,S+1),
  action float32 (B,S,A), reward float32 (B,S), done float32 (B,S).
"""

from __future__ import annotations

import numpy as np

from vtt.replay.store import NotEnoughData, SequenceStore

_REJECTION_ROUNDS = 8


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
        """A tactile window for each vision window, sharing no frame with it. Changes
        ``vision`` in place only where a vision window has no admissible partner at all."""
        store, s = self.store, self.seq_len
        other_episode = store.num_episodes_with_windows >= 2

        def conflicts(v: np.ndarray, t: np.ndarray) -> np.ndarray:
            uid_v, pos_v = store._window_meta(v)
            uid_t, pos_t = store._window_meta(t)
            same = uid_t == uid_v
            if other_episode:
                return same
            return same & (np.abs(pos_t - pos_v) <= s)

        tactile = store._draw_ends(self.rng, len(vision))
        bad = np.flatnonzero(conflicts(vision, tactile))
        for _ in range(_REJECTION_ROUNDS):
            if len(bad) == 0:
                return tactile
            tactile[bad] = store._draw_ends(self.rng, len(bad))
            bad = bad[conflicts(vision[bad], tactile[bad])]
        if len(bad) == 0:
            return tactile
        # Rare fallback (one episode holds nearly every window): draw exactly among the
        # admissible partners of each remaining row.
        valid = store._valid_ends()
        uid_all, pos_all = store._window_meta(valid)
        if not other_episode:
            # One episode: its windows have consecutive positions lo..hi; a window has a
            # disjoint partner iff it lies more than S from one end.
            lo, hi = pos_all.min(), pos_all.max()
            eligible = valid[(pos_all - lo > s) | (hi - pos_all > s)]
            if len(eligible) == 0:
                raise NotEnoughData(
                    "misaligned pairs need two windows that share no frame; the store holds "
                    f"{store.num_windows} overlapping windows of one episode"
                )
        for i in bad:
            uid_v, pos_v = store._window_meta(vision[i : i + 1])
            ok = uid_all != uid_v[0]
            if not other_episode:
                ok |= np.abs(pos_all - pos_v[0]) > s
                if not ok.any():  # this vision window has no partner: redraw it
                    vision[i] = eligible[self.rng.integers(0, len(eligible))]
                    _, pos_v = store._window_meta(vision[i : i + 1])
                    ok = np.abs(pos_all - pos_v[0]) > s
            choices = valid[ok]
            tactile[i] = choices[self.rng.integers(0, len(choices))]
        return tactile


def _check_batch(batch_size: int) -> None:
    if isinstance(batch_size, bool) or not isinstance(batch_size, int | np.integer):
        raise ValueError(f"batch_size must be an int, got {type(batch_size).__name__}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
