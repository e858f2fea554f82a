"""vtt.replay.table: each acceptance rule on its own, no transport; real StepChunks."""

from __future__ import annotations

import numpy as np
import pytest

from proto.messages import StepChunk
from tests.replay.conftest import IMAGE, frame_rgb
from vtt.replay import SequenceStore
from vtt.replay.table import DUPLICATE, EARLY, REFUSE, STORE, ReplayTable

A = 3


def chunk(seq: int, first: int, k: int, episode: int = 0, actor: str = "a0", task: str = "reach",
          action_dim: int = A, end: bool = False, version: int = 0) -> StepChunk:
    pos = np.arange(first + 1, first + k + 1)
    done = np.zeros(k, bool)
    done[-1] = end
    return StepChunk(
        run="r", actor_id=actor, episode_id=episode, chunk_seq=seq, first_step=first,
        policy_version=version, task=task, rgb=frame_rgb(episode, pos),
        wrench=np.zeros((k, 6), np.float32), contact=np.zeros(k, bool),
        action=np.zeros((k, action_dim), np.float32), reward=pos.astype(np.float32),
        terminated=done, truncated=np.zeros(k, bool),
        **({"rgb0": frame_rgb(episode, [0])[0], "wrench0": np.zeros(6, np.float32),
            "contact0": False} if first == 0 else {}),
    )


@pytest.fixture
def table() -> ReplayTable:
    return ReplayTable(SequenceStore(1000, A, seq_len=2, image_shape=IMAGE), task="reach")


def admit_and_insert(table: ReplayTable, c: StepChunk):
    admission = table.admit(c)
    if admission.outcome == STORE:
        table.insert(c, admission)
    return admission


def test_chunks_in_order_are_stored_and_their_versions_tracked(table):
    assert admit_and_insert(table, chunk(0, 0, 4, version=2)).new_episode
    second = admit_and_insert(table, chunk(1, 4, 4, version=5))
    assert second.outcome == STORE and not second.new_episode
    assert table.store.episode_length(("a0", 0)) == 8
    assert table.max_policy_version == 5


def test_admit_changes_nothing(table):
    c = chunk(0, 0, 4)
    assert table.admit(c).outcome == STORE and table.admit(c).outcome == STORE
    assert table.store.num_steps == 0 and ("a0", 0) not in table.seen


def test_a_stored_sequence_number_is_a_duplicate_and_so_are_stored_steps_under_a_new_one(table):
    admit_and_insert(table, chunk(0, 0, 4))
    assert table.admit(chunk(0, 0, 4)).outcome == DUPLICATE
    # the same steps again under another seq (a resend older than the dedupe window)
    assert table.admit(chunk(9, 0, 4)).outcome == DUPLICATE
    assert table.admit(chunk(9, 2, 2)).outcome == DUPLICATE


def test_another_task_or_action_size_is_refused_with_what_the_replay_stores(table):
    for c in (chunk(0, 0, 4, task="pushing"), chunk(0, 0, 4, action_dim=A + 1)):
        admission = table.admit(c)
        assert (admission.outcome, admission.reason) == (REFUSE, "store_error")
        assert "task reach, action dim 3" in admission.detail
    any_task = ReplayTable(SequenceStore(100, A, seq_len=2, image_shape=IMAGE), task=None)
    assert any_task.admit(chunk(0, 0, 4, task="pushing")).outcome == STORE
    assert any_task.admit(chunk(0, 0, 4, action_dim=A + 1)).reason == "store_error"


def test_an_episode_must_begin_at_its_first_step(table):
    admission = table.admit(chunk(0, 4, 4))
    assert (admission.outcome, admission.reason) == (REFUSE, "unknown_episode")


def test_a_gap_is_early_and_an_overlap_or_a_finished_episode_is_refused(table):
    admit_and_insert(table, chunk(0, 0, 4))
    assert (table.admit(chunk(1, 5, 4)).outcome, table.admit(chunk(1, 5, 4)).reason) == (
        EARLY, "out_of_order")
    assert table.admit(chunk(1, 2, 4)).reason == "overlap"
    admit_and_insert(table, chunk(1, 4, 4, end=True))
    assert table.admit(chunk(2, 8, 4)).reason == "overlap"


def test_episodes_of_actors_and_ids_are_apart(table):
    admit_and_insert(table, chunk(0, 0, 4))
    assert table.admit(chunk(0, 0, 4, actor="a1")).outcome == STORE
    assert table.admit(chunk(1, 0, 4, episode=1)).outcome == STORE


def test_insert_takes_only_what_admit_said_store(table):
    c = chunk(0, 0, 4)
    admit_and_insert(table, c)
    with pytest.raises(ValueError, match="duplicate"):
        table.insert(c, table.admit(c))
