"""The shared PyBullet env: spaces, seeding, wrench calibration, contact, action checks."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import user_error
from vtt import envs
from vtt.envs.base import TABLE_TOP_Z


@pytest.fixture(scope="module")
def pushing():
    env = envs.make("pushing", seed=0)
    yield env
    env.close()


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    frames, wrenches = [obs["rgb"]], [obs["wrench"]]
    for a in actions:
        obs, *_ = env.step(a)
        frames.append(obs["rgb"])
        wrenches.append(obs["wrench"])
    return np.stack(frames), np.stack(wrenches)


def test_registry_lists_all_tasks_and_rejects_unknown():
    assert set(envs.TASKS) == {"reach", "pushing", "picking", "door", "peg_insertion"}
    with pytest.raises(ValueError, match="unknown task"):
        envs.make("juggling")
    with pytest.raises(ValueError, match="unknown env option"):
        envs.make("reach", no_such_option=1)
    with pytest.raises(ValueError, match="renderer"):
        envs.make("reach", renderer="vulkan")


def test_observation_shapes_dtypes_and_spaces(pushing):
    obs, info = pushing.reset(seed=3)
    assert obs["rgb"].shape == (3, 84, 84) and obs["rgb"].dtype == np.uint8
    assert obs["wrench"].shape == (6,) and obs["wrench"].dtype == np.float32
    assert pushing.observation_space.contains(obs)
    assert pushing.action_space.shape == (3,) and pushing.action_space.dtype == np.float32
    assert pushing.task == "pushing" and pushing.max_episode_steps == 200
    obs, reward, terminated, truncated, info = pushing.step(pushing.action_space.sample())
    assert pushing.observation_space.contains(obs)
    assert isinstance(reward, float) and isinstance(info["contact"], bool)
    assert isinstance(info["success"], bool) and "block_target_distance" in info
    assert obs["rgb"].std() > 5  # a real picture, not a blank frame


def test_same_seed_same_episode_and_different_seeds_differ(pushing):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (6, 3)).astype(np.float32)
    actions[:, 2] = -1.0  # go down so that something touches something
    f1, w1 = _rollout(pushing, 11, actions)
    _rollout(pushing, 12, actions[::-1])  # a different episode in between
    f2, w2 = _rollout(pushing, 11, actions)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(w1, w2)
    f3, _ = _rollout(pushing, 12, actions)
    assert not np.array_equal(f1[0], f3[0])


def test_make_seed_seeds_first_reset():
    a, b = envs.make("reach", seed=5), envs.make("reach", seed=5)
    try:
        np.testing.assert_array_equal(a.reset()[0]["rgb"], b.reset()[0]["rgb"])
    finally:
        a.close()
        b.close()


@pytest.fixture()
def reach():
    env = envs.make("reach", seed=0)
    yield env
    env.close()


def test_wrench_near_zero_in_free_space_and_large_on_table_contact(reach):
    obs, info = reach.reset(seed=1)
    # the (static) block out of the way
    reach.p.resetBasePositionAndOrientation(reach.block, (0.9, 0.4, 0.04), (0, 0, 0, 1))
    assert np.linalg.norm(obs["wrench"][:3]) < 1.0
    peak_free = 0.0
    for _ in range(3):  # free-space motion, sideways and up
        obs, *_ , info = reach.step(np.array([0.5, 0.5, 1.0], np.float32))
        peak_free = max(peak_free, float(np.linalg.norm(obs["wrench"][:3])))
        assert not info["contact"]
    assert peak_free < 5.0
    contact_force = 0.0
    for _ in range(25):  # drive the hand down into the table
        obs, *_, info = reach.step(np.array([0, 0, -1], np.float32))
        if info["contact"]:
            contact_force = max(contact_force, float(np.linalg.norm(obs["wrench"][:3])))
    assert info["contact"]
    assert info["ee_pos"][2] < TABLE_TOP_Z + 0.02
    assert contact_force > 30.0


def test_contact_flag_agrees_with_forced_collision(reach):
    reach.reset(seed=2)
    ee = reach.ee_pos()
    h = reach.cfg.block_half
    # the (static) block right under the fingertips, 8 cm below them; lower the hand onto it
    reach.p.resetBasePositionAndOrientation(reach.block, (ee[0], ee[1], ee[2] - h - 0.08),
                                            (0, 0, 0, 1))
    top = ee[2] - 0.08
    first = None
    for t in range(20):
        _, _, term, _, info = reach.step(np.array([0, 0, -0.5], np.float32))
        if info["contact"]:
            first = t
            break
        assert info["ee_pos"][2] > top  # no contact reported while clear of the block
    assert first is not None and term  # touching the block is reach's success
    assert info["ee_pos"][2] < top + 0.02  # reported when the fingertips reach the top


def test_contact_from_wrench_option():
    env = envs.make("reach", seed=0, contact_from_wrench=True, contact_force_threshold=15.0)
    try:
        _, info = env.reset()
        assert not info["contact"] and info["wrench_norm"] < 15.0
        for _ in range(30):
            _, _, term, _, info = env.step(env.expert_action())
            if term:
                break
        assert info["sim_contact"]
        assert info["contact"] == (info["wrench_norm"] > 15.0)
    finally:
        env.close()


def test_actions_are_clipped_and_wrong_shapes_rejected(reach):
    reach.reset(seed=4)
    reach.p.resetBasePositionAndOrientation(reach.block, (0.9, 0.4, 0.04), (0, 0, 0, 1))
    start = reach.ee_pos()
    reach.step(np.array([-100.0, 0.0, 0.0], np.float32))
    moved = start[0] - reach.ee_pos()[0]
    assert moved == pytest.approx(reach.cfg.action_scale, abs=1e-3)  # clipped to |a| = 1
    with pytest.raises(ValueError, match="shape"):
        reach.step(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="finite"):
        reach.step(np.array([np.nan, 0, 0], np.float32))


def test_truncation_at_max_episode_steps():
    env = envs.make("reach", seed=0, max_episode_steps=5)
    try:
        env.reset()
        for t in range(5):
            _, _, terminated, truncated, _ = env.step(np.array([0, 0, 1], np.float32))
            assert not terminated
            assert truncated == (t == 4)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(3, np.float32))
    finally:
        env.close()


def test_cli_commands_envs_check_bench_and_viz(capsys, tmp_path):
    import json

    from services.cli import main

    assert main(["envs", "check", "--episodes", "1", "--tasks", "reach", "--json"]) == 0
    check = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert check["reach"]["episodes"] == 1 and check["reach"]["success_rate"] == 1.0
    assert main(["envs", "check", "--episodes", "1", "--tasks", "picking", "--policy", "random",
                 "--json"]) == 0
    random_check = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["picking"]
    assert random_check["policy"] == "random" and 0 <= random_check["contact_rate"] <= 1
    assert main(["bench", "env", "--task", "pushing", "--steps", "30", "--json"]) == 0
    bench = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert bench["task"] == "pushing" and bench["steps_per_s"] > 0
    assert bench["render_ms"] > 0 and bench["physics_ms"] > 0
    assert 1 <= bench["mean_substeps"] <= bench["max_substeps"] == 100
    assert main(["viz", "env", "--task", "reach", "--out", str(tmp_path), "--steps", "5"]) == 0
    path = capsys.readouterr().out.strip().splitlines()[-1]
    assert path.endswith(".png") and (tmp_path / "reach_seed0.png").stat().st_size > 1000
    assert "juggling" in user_error(capsys, ["envs", "check", "--tasks", "juggling", "--json"])
