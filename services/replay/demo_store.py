"""The replay's demonstration table: a recorded set (`services/data/demos.py`) in a store of its
own, from which every model and SAC batch draws a fixed fraction of its windows (RLPD's
symmetric sampling: half by default).

    demos = DemoStore.load(folder, task, action_dim, seq_len, image_shape, seed)
    demos.windows(batch_size, ratio)   # how many of a batch's windows are demonstrations

The set is loaded whole at the start and never evicted; its steps are not inserts of the
rate limiter (which paces updates against online collection only), and a batch's windows
count against the limiter whichever table they come from. The alignment step's misaligned
pairs come from the online table only.
"""

from __future__ import annotations

from pathlib import Path

from services.data.demos import check_fits, demo_summary, read_demos
from vtt.replay import SequenceStore, WindowSampler
from vtt.replay.table import STORE, ReplayTable

MODEL_KINDS = ("model", "sac")  # the batch kinds that mix in demonstrations


class DemoStore:
    def __init__(self, store: SequenceStore, sampler: WindowSampler, summary: dict):
        self.store, self.sampler, self.summary = store, sampler, summary

    @classmethod
    def load(cls, folder, task: str | None, action_dim: int, seq_len: int,
             image_shape: tuple[int, ...], seed: int = 0) -> DemoStore:
        """Read and check the set (DemoError naming what does not fit) and store it whole."""
        manifest, chunks = read_demos(folder)
        check_fits(manifest, folder, task or manifest["task"], action_dim, image_shape)
        store = SequenceStore(max(int(manifest["steps"]), 1) + len(manifest["episodes"]),
                              action_dim, seq_len, tuple(image_shape))
        table = ReplayTable(store, task)
        for chunk in chunks:
            admission = table.admit(chunk)
            if admission.outcome != STORE:
                raise ValueError(f"--demos {folder}: chunk {chunk.chunk_seq} not storable "
                                 f"({admission.outcome} {admission.reason})")
            table.insert(chunk, admission)
        if store.num_windows == 0:
            raise ValueError(f"--demos {Path(folder)}: no episode of the set is longer than "
                             f"the {seq_len}-step windows the model trains on")
        summary = demo_summary(folder, manifest) | {"windows": int(store.num_windows)}
        return cls(store, WindowSampler(store, seq_len, seed), summary)

    @staticmethod
    def windows(batch_size: int, ratio: float) -> int:
        """Demonstration windows in a batch of `batch_size` (at least one online window)."""
        return min(batch_size - 1, int(round(ratio * batch_size))) if batch_size > 1 else 0
