"""The door and peg-insertion tasks: spaces, seeding, success detection, experts, variation."""

from __future__ import annotations

import numpy as np
import pytest

from vtt import envs
from vtt.envs.door import DoorEnv
from vtt.envs.peg_insertion import PegInsertionEnv

TASKS = ("door", "peg_insertion")


@pytest.fixture(scope="module")
def door():
    env = envs.make("door")
    yield env
    env.close()


@pytest.fixture(scope="module")
def peg():
    env = envs.make("peg_insertion")
    yield env
    env.close()


def _envs(door, peg):
    return {"door": door, "peg_insertion": peg}


def run_expert(env, seed: int) -> tuple[bool, int, dict]:
    _, info = env.reset(seed=seed)
    steps = 0
    while steps < env.max_episode_steps:
        _, _, terminated, truncated, info = env.step(env.expert_action())
        steps += 1
        if terminated or truncated:
            break
    return info["success"], steps, info


def rollout(env, seed: int, steps: int = 10) -> list[np.ndarray]:
    """Frames, wrenches and rewards of a seeded episode under seeded random actions."""
    obs, _ = env.reset(seed=seed)
    out = [obs["rgb"].copy(), obs["wrench"].copy()]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, reward, _, _, info = env.step(rng.uniform(-1, 1, env.action_dim).astype(np.float32))
        out += [obs["rgb"].copy(), obs["wrench"].copy(), np.array([reward, info["contact"]])]
    return out


@pytest.mark.parametrize("task", TASKS)
def test_spaces_and_shapes(task, door, peg):
    env = _envs(door, peg)[task]
    assert env.task == task
    assert env.max_episode_steps == 200
    assert env.action_space.shape == (envs.ACTION_DIMS[task],)
    assert env.action_space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (3, 84, 84) and obs["rgb"].dtype == np.uint8
    assert obs["wrench"].shape == (6,) and obs["wrench"].dtype == np.float32
    assert env.observation_space.contains(obs)
    a = env.expert_action()
    assert a.shape == env.action_space.shape and a.dtype == np.float32
    assert env.action_space.contains(a)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and np.isfinite(reward)
    assert isinstance(info["contact"], bool) and isinstance(info["success"], bool)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(env.action_dim + 1, np.float32))


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_episode(task, door, peg):
    env = _envs(door, peg)[task]
    a, b = rollout(env, 5), rollout(env, 5)  # same env, reset twice with one seed
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    fresh = envs.make(task, seed=5)  # a new env seeded through make() agrees too
    try:
        c = rollout(fresh, 5)
    finally:
        fresh.close()
    assert all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))
    d = rollout(env, 6)
    assert not np.array_equal(a[0], d[0])  # another seed, another scene


def test_door_success_on_placed_open_door(door):
    door.reset(seed=1)
    door.set_hinge_angle(0.3)
    _, reward, terminated, _, info = door.step(np.zeros(5, np.float32))
    assert not info["success"] and not terminated
    assert reward == pytest.approx(-10.0 * (0.58 - info["hinge_angle"]), abs=1e-6)
    door.set_hinge_angle(0.62)
    _, reward, terminated, _, info = door.step(np.zeros(5, np.float32))
    assert info["hinge_angle"] > 0.58
    assert info["success"] and terminated and reward == pytest.approx(25.0)


def test_peg_success_on_placed_inserted_peg(peg):
    peg.reset(seed=2)
    hole = peg.hole_pos()
    # above the hole, aligned: not yet a success, the depth term is paid
    peg.set_peg_pose(hole + np.array([0.0, 0.0, 0.03]))
    _, reward, terminated, _, info = peg.step(np.zeros(3, np.float32))
    assert not info["success"] and not terminated and not info["contact"]
    assert info["xy_error"] < 0.005 and info["depth"] < 0
    assert reward > 0
    # fully inside the hole
    peg.set_peg_pose(hole + np.array([0.0, 0.0, -0.045]))
    _, reward, terminated, _, info = peg.step(np.zeros(3, np.float32))
    assert info["depth"] > 0.04 and info["xy_error"] < 0.005
    assert info["success"] and terminated and reward == pytest.approx(25.0)


def test_peg_off_target_is_not_success_and_touches(peg):
    peg.reset(seed=3)
    hole = peg.hole_pos()
    # resting on the block top next to the hole: contact through the peg, no success
    peg.set_peg_pose(hole + np.array([0.035, 0.0, 0.0]))
    for _ in range(2):
        _, reward, terminated, _, info = peg.step(np.array([0, 0, -0.5], np.float32))
    assert info["contact"] and not info["success"] and not terminated
    # within the reference's 5.8 cm alignment band: paid for height, 0.2 - z (its frame)
    assert 0.03 < info["xy_error"] < 0.058
    assert reward == pytest.approx(0.2 - (info["peg_top"] - 0.025))
    peg.set_peg_pose(hole + np.array([0.0, 0.09, 0.02]))  # outside it: 5 * (0.058 - xy error)
    _, reward, _, _, info = peg.step(np.zeros(3, np.float32))
    assert info["xy_error"] > 0.058 and reward == pytest.approx(5 * (0.058 - info["xy_error"]))


def test_peg_is_held_and_free_space_has_no_contact(peg):
    obs, info = peg.reset(seed=4)
    assert not info["contact"]  # the grasp itself is not a contact
    assert np.linalg.norm(obs["wrench"][:3]) < 3.0  # hand and peg weight removed
    offset = peg.peg_bottom() - peg.ee_pos()
    for _ in range(5):
        peg.step(np.array([1.0, -1.0, 0.5], np.float32))
    np.testing.assert_allclose(peg.peg_bottom() - peg.ee_pos(), offset, atol=2e-3)


@pytest.mark.parametrize("seed", [0, 1])
def test_door_expert_opens_closed_door(seed):
    env = DoorEnv(curriculum=False)
    try:
        ok, steps, info = run_expert(env, seed)
    finally:
        env.close()
    assert ok and info["hinge_angle"] > 0.58 and steps < 200


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_peg_expert_inserts(peg, seed):
    ok, steps, info = run_expert(peg, seed)
    assert ok and info["depth"] > 0.04 and steps < 200


def test_door_grasp_is_a_contact(door):
    door.reset(seed=0)
    touched = False
    for _ in range(60):
        _, _, terminated, _, info = door.step(door.expert_action())
        touched |= info["contact"] and info["handle_contact"]
        if terminated:
            break
    assert touched and info["success"]


def test_door_colours_differ_across_seeds(door):
    colours = []
    for seed in range(4):
        door.reset(seed=seed)
        shapes = door.p.getVisualShapeData(door.door)
        panel = [s[7] for s in shapes if s[1] == 0][0]
        frame = [s[7] for s in shapes if s[1] == -1][0]
        colours.append((panel, frame))
    assert len({c[0] for c in colours}) == 4 and len({c[1] for c in colours}) == 4


def test_peg_start_varies_across_seeds_and_the_hole_is_fixed(peg):
    holes, starts = [], []
    for seed in range(3):
        peg.reset(seed=seed)
        holes.append(tuple(np.round(peg.hole_pos(), 4)))
        starts.append(tuple(np.round(peg.ee_pos(), 4)))
    assert len(set(holes)) == 1 and holes[0][:2] == (0.525, 0.0)  # the reference's hole
    assert len(set(starts)) == 3


def test_door_curriculum_starts_open_eval_closed(door):
    angles = [door.reset(seed=s)[1]["hinge_angle"] for s in range(6)]
    assert all(-1e-3 <= a <= 0.6 + 1e-3 for a in angles)  # the reference's 0.6 * U(0, 1)
    assert max(angles) > 0.05 and len({round(a, 4) for a in angles}) > 3
    closed = DoorEnv(curriculum=False)
    try:
        for s in range(3):
            assert abs(closed.reset(seed=s)[1]["hinge_angle"]) < 1e-3
    finally:
        closed.close()


def test_bad_options_raise():
    with pytest.raises(ValueError, match="initial_angle_range"):
        DoorEnv(initial_angle_range=(0.3, 0.1))
    with pytest.raises(ValueError, match="low"):
        PegInsertionEnv(hole_low=(0.7, 0.0), hole_high=(0.5, 0.1))
    with pytest.raises(ValueError, match="unknown env option"):
        envs.make("door", no_such_option=1)


@pytest.mark.slow
@pytest.mark.parametrize(("task", "overrides", "minimum"), [
    ("peg_insertion", {}, 0.8),
    ("door", {"curriculum": False}, 0.6),
    ("door", {}, 0.6),
])
def test_expert_success_rate_20_seeds(task, overrides, minimum):
    env = envs.make(task, **overrides)
    try:
        results = [run_expert(env, seed)[0] for seed in range(20)]
    finally:
        env.close()
    assert np.mean(results) >= minimum
