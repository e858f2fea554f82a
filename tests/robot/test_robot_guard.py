"""The guard's hold (vtt/acting/core.py) on a real PyBullet env and on the fake robot cell.

The cell: the fake robot's pushing sim with its block made heavy (45-55 kg) and the nominal
layout, so that a hand moving +y at 2 cm a step presses on the block from its sixth frame on
with ~200 N, every time. A tiny VTT's alignment head is fitted (the agent's BCE, a few seconds)
on one clean such episode: aligned pairs, and misaligned ones whose wrench is the pressing
hand's while the image shows the free one or the other way round. The policy acts the
constant push. With a frozen camera from step 1 (or the wrench dropping out, in the sim), the
image stops showing the hand reaching the block while the wrench says it presses: the rule
must hold within K steps of the first pressed frame, and never on the clean episode.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.robot.fake import CELL_SIM
from tests.guard.guard_support import constant_actor, fit_alignment, tiny_config
from tests.robot.test_robot_fake import Cell, FakeRobotProcess
from vtt import envs
from vtt.acting import ActorCore, ChunkList
from vtt.acting.core import ActorObserver
from vtt.guard import FROZEN_REASON, GuardConfig

CELL = ("--image-size", "84", "--encoding", "rgb8", "--sim-set", "randomize=false",
        "--sim-set", "block_mass=45,55")
SIM = {**CELL_SIM, "randomize": False, "block_mass": (45.0, 55.0)}
PUSH = np.array([0.0, 1.0, 0.0], np.float32)  # the robot env's: 2 cm a step along +y
SIM_PUSH = PUSH * 0.02 / 0.06  # the same displacement as a sim action (6 cm at |a| = 1)
GUARD = GuardConfig(threshold=0.5, k=2, window=1)
STEPS = 12


@pytest.fixture(scope="module")
def fitted():
    """(agent config, policy weights, index of the first pressed frame) of the cell."""
    env = envs.make("pushing", seed=0, **SIM)
    frames = [env.reset(seed=0)[0]] + [env.step(SIM_PUSH)[0] for _ in range(10)]
    env.close()
    rgb = np.stack([f["rgb"] for f in frames])
    wrench = np.stack([f["wrench"] for f in frames])
    pressed = np.linalg.norm(wrench[:, :3], axis=1) > 15.0
    first = int(np.argmax(pressed))
    assert 2 <= first <= 7 and pressed[first:].all(), np.linalg.norm(wrench[:, :3], axis=1)
    cfg = tiny_config()
    weights = fit_alignment(cfg, rgb, wrench, pressed, steps=200)
    return cfg, weights | constant_actor(cfg, SIM_PUSH), first


def run_core(env, cfg, weights, push: np.ndarray) -> tuple[ActorCore, np.ndarray, np.ndarray]:
    """One actor core with the guard armed over STEPS steps: (core, truncated, actions)."""
    chunks = ChunkList()
    core = ActorCore([env], cfg, chunks, chunk_steps=4, explore=False, guard=GUARD)
    core.offer(1, {**weights, **constant_actor(cfg, push)})
    core.run(max_steps=STEPS)
    truncated = np.concatenate([c["truncated"] for c, _ in chunks.chunks])
    actions = np.concatenate([c["action"] for c, _ in chunks.chunks])
    return core, truncated, actions


def test_actor_core_holds_a_sim_env_whose_wrench_drops_out(fitted):
    cfg, weights, first = fitted
    for fault in (None, "dropout"):
        env = envs.make("pushing", seed=0, max_episode_steps=STEPS, fault=fault,
                        fault_start=first, **SIM)
        try:
            core, truncated, actions = run_core(env, cfg, weights, SIM_PUSH)
        finally:
            env.close()
        if fault is None:
            assert core.guard_stops == 0
            assert truncated.tolist() == [False] * (STEPS - 1) + [True]  # the time limit only
            continue
        held = int(np.argmax(truncated))  # the hold step ends the episode (truncated)
        assert core.guard_stops >= 1 and first <= held <= first + GUARD.k, (first, held)
        np.testing.assert_array_equal(actions[held], 0.0)  # the hold: no displacement


def _cell(fake: FakeRobotProcess) -> Cell:
    return Cell(fake, max_episode_steps=STEPS,
                safety={"force_limit_n": 1000.0, "torque_limit_nm": 1000.0,
                        "workspace_low": [0.3, -0.25, 0.01]})


@pytest.mark.parametrize("fault", [None, "frozen"])
def test_the_rule_holds_the_fake_robot_within_k_steps_of_a_frozen_camera(fitted, tmp_path, fault):
    cfg, weights, first = fitted
    extra = CELL if fault is None else (*CELL, "--fault", fault, "--fault-start", "1")
    fake = FakeRobotProcess(tmp_path, *extra, seed=0)
    cell = None
    try:
        cell = _cell(fake)
        core, truncated, actions = run_core(cell.env, cfg, weights, PUSH)
        wire = cell.wire()
    finally:
        if cell is not None:
            cell.close()
        fake.close()
    if fault is None:
        assert core.guard_stops == 0
        assert truncated.tolist() == [False] * (STEPS - 1) + [True]
        return
    held = int(np.argmax(truncated))
    assert core.guard_stops >= 1 and first <= held <= first + GUARD.k, (first, held, truncated)
    np.testing.assert_array_equal(actions[held], 0.0)
    # the hold on the wire: while the hand presses on the block it barely moves, so a push
    # target runs 2 cm ahead of the hand (+y) and the hold's, the measured hand, falls back
    y = [p.position[1] for p in wire]
    assert len(y) > held and y[held] < y[held - 1] - 0.01, (held, np.round(y, 3))


class _Stops(ActorObserver):
    def __init__(self):
        self.reasons = []

    def guard_stop(self, reason: str) -> None:
        self.reasons.append(reason)


@pytest.mark.parametrize("fault", [None, "frozen"])
def test_the_frozen_image_rule_holds_the_fake_robot_with_no_threshold(fitted, tmp_path, fault):
    """The frozen-image rule alone (no score threshold): a camera frozen from step 3 stops the
    cell after `frozen_k` repeated frames, for reason frozen_image; the clean cell's frames
    never repeat (the hand moves, and presses the block with sensor-visible motion)."""
    cfg, weights, _ = fitted
    start, k = 3, 3
    extra = CELL if fault is None else (*CELL, "--fault", fault, "--fault-start", str(start))
    fake = FakeRobotProcess(tmp_path, *extra, seed=0)
    cell = None
    stops = _Stops()
    try:
        cell = _cell(fake)
        chunks = ChunkList()
        core = ActorCore([cell.env], cfg, chunks, chunk_steps=4, explore=False,
                         guard=GuardConfig(frozen_k=k), observer=stops)
        core.offer(1, {**weights, **constant_actor(cfg, PUSH)})
        core.run(max_steps=STEPS)
    finally:
        if cell is not None:
            cell.close()
        fake.close()
    truncated = np.concatenate([c["truncated"] for c, _ in chunks.chunks])
    if fault is None:
        assert stops.reasons == [] and core.guard_stops == 0
        assert truncated.tolist() == [False] * (STEPS - 1) + [True]
        return
    # frames start-1..start-1+k are the same image (the fault repeats frame start-1): the
    # k-th repeat is seen at the act on frame start-1+k, whose action is the hold that ends
    # the episode; the next episode freezes at its own step `start` again
    assert stops.reasons and set(stops.reasons) == {FROZEN_REASON}
    assert int(np.argmax(truncated)) == start + k - 1, truncated
