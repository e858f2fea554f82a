"""Reach, pushing, picking: solved and failed states are detected, rewards are the
reference's, scripted controllers succeed."""

from __future__ import annotations

import numpy as np
import pytest

from vtt import envs

MY_TASKS = ("reach", "pushing", "picking")


def run_expert(env, seed):
    obs, info = env.reset(seed=seed)
    total = 0.0
    for t in range(env.max_episode_steps):
        a = env.expert_action()
        assert a.shape == env.action_space.shape and env.action_space.contains(a)
        obs, r, terminated, truncated, info = env.step(a)
        total += r
        if terminated or truncated:
            return info["success"], t + 1, total, terminated
    raise AssertionError("episode did not end within max_episode_steps")


@pytest.mark.parametrize("task", MY_TASKS)
def test_scripted_controller_succeeds_on_a_few_seeds(task):
    env = envs.make(task)
    try:
        results = [run_expert(env, seed) for seed in range(3)]
    finally:
        env.close()
    assert sum(r[0] for r in results) >= 2, results
    for success, _, total, terminated in results:
        assert terminated == success
        if success:
            assert total > 25.0 - 200  # the +25 bonus arrived


def test_reach_touch_is_success():
    env = envs.make("reach", seed=0)
    try:
        env.reset()
        ee = env.ee_pos()
        h = env.cfg.block_half
        # move the (static) block up under the fingertips so that they touch
        env.p.resetBasePositionAndOrientation(env.block, (ee[0], ee[1], ee[2] - h - 0.002),
                                              (0, 0, 0, 1))
        _, reward, terminated, _, info = env.step(np.array([0, 0, -0.3], np.float32))
        assert info["success"] and info["contact"] and terminated
        assert reward > 20.0
    finally:
        env.close()


def test_pushing_block_on_target_is_success_and_away_is_not():
    env = envs.make("pushing", seed=0)
    try:
        _, info = env.reset()
        assert not info["success"] and info["block_target_distance"] > 0.077
        h = env.cfg.block_half
        t = env.target_pos()
        env.p.resetBasePositionAndOrientation(env.block, (t[0] + 0.05, t[1], h), (0, 0, 0, 1))
        _, reward, terminated, _, info = env.step(np.zeros(3, np.float32))
        assert info["success"] and terminated and reward == pytest.approx(25.0)
        env.reset(seed=1)
        t = env.target_pos()
        env.p.resetBasePositionAndOrientation(env.block, (t[0] + 0.09, t[1], h), (0, 0, 0, 1))
        _, reward, terminated, _, info = env.step(np.zeros(3, np.float32))
        assert not info["success"] and not terminated and reward == 0.0
    finally:
        env.close()


def test_pushing_block_leaving_the_workspace_ends_the_episode_without_reward():
    env = envs.make("pushing", seed=3)
    try:
        env.reset()
        h = env.cfg.block_half
        env.p.resetBasePositionAndOrientation(env.block, (0.58, 0.0, h), (0, 0, 0, 1))  # x > 0.55
        _, reward, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        assert info["failed"] and not info["success"] and terminated and not truncated
        assert reward == 0.0
    finally:
        env.close()


def test_pushing_shaped_reward_option():
    env = envs.make("pushing", seed=0, shaped_reward=True)
    try:
        env.reset()
        _, reward, _, _, info = env.step(np.zeros(3, np.float32))
        expected = -info["block_target_distance"] - 0.5 * info["hand_block_distance"]
        assert reward == pytest.approx(expected)
    finally:
        env.close()


def test_picking_lifted_block_is_success_and_randomises_size():
    env = envs.make("picking", seed=0)
    try:
        _, info0 = env.reset()
        assert not info0["success"] and info0["lift"] < 0.01
        half = env.half
        env.p.resetBasePositionAndOrientation(env.block, (0.6, 0.0, half + 0.15), (0, 0, 0, 1))
        _, reward, terminated, _, info = env.step(np.array([0, 0, 0, 1], np.float32))
        assert info["success"] and terminated and reward == pytest.approx(25.0)
        halves, masses = set(), set()
        for seed in range(3):
            env.reset(seed=seed)
            halves.add(round(env.half, 5))
            masses.add(round(env.block_mass, 5))
            assert 0.025 * 0.65 <= env.half <= 0.025 * 0.8 and 7.5 <= env.block_mass <= 10.0
        assert len(halves) == 3 and len(masses) == 3
        # the rebuilt block does not break seeding
        env.reset(seed=7)
        a = env.step(np.array([0.3, 0.2, -1, 1], np.float32))[0]
        env.reset(seed=8)
        env.reset(seed=7)
        b = env.step(np.array([0.3, 0.2, -1, 1], np.float32))[0]
        np.testing.assert_array_equal(a["rgb"], b["rgb"])
        np.testing.assert_array_equal(a["wrench"], b["wrench"])
    finally:
        env.close()


def test_picking_held_block_reads_as_the_reference_grasp_and_pays_its_reward():
    """The reference's 'touching' term: raw flange force <= -50 N (a 7.5-10 kg cube held)."""
    env = envs.make("picking", seed=2)
    try:
        env.reset()
        rewards, forces = [], []
        for _ in range(env.max_episode_steps):
            obs, r, terminated, truncated, info = env.step(env.expert_action())
            if info["grasping"] and not info["success"]:
                rewards.append((r, float(info["block_pos"][2])))
                forces.append(env.raw_axial_force())
            if terminated or truncated:
                break
        assert info["success"]
        assert rewards and all(r == pytest.approx(0.2 + 5 * (z - 0.025)) for r, z in rewards)
        assert max(forces) <= -50.0
        # far from the block, no grasp: -15 * xy distance
        env.reset(seed=2)
        env.p.resetBasePositionAndOrientation(env.block, (0.56, 0.07, env.half), (0, 0, 0, 1))
        _, r, _, _, info = env.step(np.array([1, -1, 1, 0], np.float32))
        assert info["xy_distance"] > 0.08 and r == pytest.approx(-15 * info["xy_distance"])
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task,rate", [("reach", 0.8), ("pushing", 0.8), ("picking", 0.6)])
def test_scripted_controller_success_rate_20_seeds(task, rate):
    env = envs.make(task)
    try:
        wins = sum(run_expert(env, seed)[0] for seed in range(20))
    finally:
        env.close()
    assert wins / 20 >= rate


def test_pushing_contact_label_is_set_while_the_hand_pushes():
    """A push is intermittent within an action; the label must still see it."""
    env = envs.make("pushing", seed=1)
    try:
        env.reset(seed=1)
        contacts = []
        for _ in range(env.max_episode_steps):
            _, _, term, trunc, info = env.step(env.expert_action())
            contacts.append(info["object_contact"])
            if term or trunc:
                break
        assert info["success"]
        assert sum(contacts) >= 2
        assert not contacts[0]  # the hand starts 12-14 cm behind the block
    finally:
        env.close()


def _pixel(env, point):
    """Where the env's camera sees a world point: (column, row), from its view/proj matrices."""
    view = np.asarray(env._view).reshape(4, 4).T  # pybullet gives column-major matrices
    proj = np.asarray(env._proj).reshape(4, 4).T
    clip = proj @ view @ np.append(np.asarray(point, np.float64), 1.0)
    ndc = clip[:3] / clip[3]
    size = env.cfg.image_size
    return (ndc[0] + 1) / 2 * size, (1 - ndc[1]) / 2 * size


def test_reach_block_and_every_hand_position_are_in_the_frame():
    env = envs.make("reach", seed=0)
    try:
        size = env.cfg.image_size
        lo, hi = np.asarray(env.cfg.workspace_low), np.asarray(env.cfg.workspace_high)
        corners = [np.where(np.array(bits) == 1, hi, lo)
                   for bits in np.ndindex(2, 2, 2)]
        margin = 4
        for corner in corners:  # the grasp point well inside, the flange 10.5 cm above it
            for point, m in ((corner, margin), (corner + np.array([0.0, 0.0, 0.105]), 0)):
                col, row = _pixel(env, point)
                assert m <= col < size - m and m <= row < size - m, (point, col, row)
        env._place_hand(corners[-1], 0.02, 0.0)  # IK reaches the highest corner nearest the camera
        col, row = _pixel(env, env.ee_pos())
        assert margin <= col < size - margin and margin <= row < size - margin
        blue = []
        for seed in range(10):
            obs, info = env.reset(seed=seed)
            col, row = _pixel(env, info["block_pos"])
            assert 0 <= col < size and 0 <= row < size
            rgb = obs["rgb"].astype(int)
            blue.append(int(((rgb[2] - rgb[0] > 80) & (rgb[2] - rgb[1] > 80)).sum()))
        # ~1% of the image: the shared defaults' 5 cm red cube gave ~50 pixels, too few for
        # the latent model to pick up (docs/RESULTS.md "Learning evidence")
        assert min(blue) >= 70, blue
    finally:
        env.close()
