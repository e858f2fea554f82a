"""The paper tasks as the reference defines them: seeded start distributions, the hand's start
relative to the object, actions that reach their commanded displacement, `--env-set`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import user_error
from vtt import envs


def _start(env, seed):
    """Everything the start distribution draws that a test can read back."""
    _, info = env.reset(seed=seed)
    parts = [env.ee_pos()]
    for key in ("block_pos", "target_pos", "hole_pos"):
        if key in info:
            parts.append(np.asarray(info[key]))
    if "hinge_angle" in info:
        parts.append(np.array([info["hinge_angle"]]))
    return np.concatenate(parts)


@pytest.mark.parametrize("task", ["pushing", "picking", "door", "peg_insertion"])
def test_same_seed_same_start_and_seeds_differ(task):
    env = envs.make(task)
    try:
        a = _start(env, 5)
        _start(env, 6)
        b = _start(env, 5)
        c = _start(env, 7)
    finally:
        env.close()
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_pushing_start_is_the_references():
    """Block in x 0.30..0.35, y 0..0.05; target 0.10..0.20 away in any direction; the hand
    0.12..0.14 behind the block on the target-block line, at the block's spawn height."""
    env = envs.make("pushing")
    reached, directions = 0, []
    try:
        for seed in range(20):
            _, info = env.reset(seed=seed)
            block, target, ee = info["block_pos"], info["target_pos"], env.ee_pos()
            assert 0.30 <= block[0] <= 0.35 and 0.0 <= block[1] <= 0.05
            d = target[:2] - block[:2]
            assert 0.10 <= np.linalg.norm(d) <= 0.20
            directions.append(np.arctan2(d[1], d[0]))
            planned = env._hand_start
            rel = planned[:2] - block[:2]
            assert 0.12 <= np.linalg.norm(rel) <= 0.14
            cos = rel @ d / (np.linalg.norm(rel) * np.linalg.norm(d))
            assert cos == pytest.approx(-1.0, abs=1e-9)  # behind the block, on the line
            assert planned[2] == pytest.approx(0.045)
            # where IK can put it (some starts near the robot's base it cannot reach, as in
            # the reference), the hand is there
            reached += np.linalg.norm(ee - planned) < 2e-3
    finally:
        env.close()
    assert reached >= 16
    assert np.ptp(np.unwrap(np.sort(directions))) > 3.0  # all round the block


def test_other_tasks_start_where_the_reference_starts():
    picking = envs.make("picking")
    door = envs.make("door")
    peg = envs.make("peg_insertion")
    try:
        for seed in range(5):
            _, info = picking.reset(seed=seed)
            b = info["block_pos"]
            assert 0.55 <= b[0] <= 0.70 and -0.075 <= b[1] <= 0.075
            np.testing.assert_allclose(picking.ee_pos(), (0.700, -0.029, 0.064), atol=2e-3)
            assert picking.finger_opening() < 2e-3  # the fingers start closed
            door.reset(seed=seed)  # IK gets the horizontal hand there within a centimetre
            np.testing.assert_allclose(door.ee_pos(), (0.599, 0.211, 0.071), atol=0.01)
            peg.reset(seed=seed)
            ee = peg.ee_pos()
            assert 0.325 <= ee[0] <= 0.725 and -0.2 <= ee[1] <= 0.2
            assert ee[2] == pytest.approx(0.175, abs=2e-3)
    finally:
        for env in (picking, door, peg):
            env.close()


@pytest.mark.parametrize("task", ["pushing", "picking", "door", "peg_insertion"])
def test_object_is_in_the_frame(task):
    """The reference's cameras: the task's object projects inside the 84x84 image."""
    env = envs.make(task, seed=0)
    try:
        _, info = env.reset()
        point = {"pushing": info.get("block_pos"), "picking": info.get("block_pos"),
                 "peg_insertion": info.get("hole_pos")}.get(task)
        if task == "door":
            point = np.array([*env.handle_xy(), 0.15])
        view = np.asarray(env._view).reshape(4, 4).T
        proj = np.asarray(env._proj).reshape(4, 4).T
        clip = proj @ view @ np.append(np.asarray(point, np.float64), 1.0)
        ndc = clip[:3] / clip[3]
        assert np.all(np.abs(ndc[:2]) < 1.0), ndc
    finally:
        env.close()


def test_a_commanded_displacement_is_reached_within_tolerance():
    env = envs.make("picking", seed=0)
    rng = np.random.default_rng(0)
    try:
        env.reset()
        # the block out of the way (but inside the workspace: outside, the episode ends)
        env.p.resetBasePositionAndOrientation(env.block, (0.52, -0.11, env.half), (0, 0, 0, 1))
        env._place_hand(np.array([0.62, 0.0, 0.11]), 0.0, 0.0)
        tol = env.cfg.move_tolerance
        for _ in range(8):
            a = np.append(rng.uniform(-0.5, 0.5, 3), 0.0).astype(np.float32)
            ee0 = env.ee_pos()
            _, _, terminated, _, info = env.step(a)
            want = ee0 + a[:3] * env.cfg.action_scale  # inside the workspace box
            assert np.linalg.norm(env.ee_pos() - want) < tol + 1e-6
            assert 1 <= info["substeps"] < env.cfg.max_substeps
            assert not terminated
        # a looser tolerance ends the move sooner
        loose = envs.make("picking", seed=0, move_tolerance=2e-3)
        try:
            loose.reset()
            loose._place_hand(np.array([0.62, 0.0, 0.11]), 0.0, 0.0)
            loose.step(np.array([0.5, 0.5, 0.5, 0.0], np.float32))
            env._place_hand(np.array([0.62, 0.0, 0.11]), 0.0, 0.0)
            env.step(np.array([0.5, 0.5, 0.5, 0.0], np.float32))
            assert loose.last_substeps < env.last_substeps
        finally:
            loose.close()
    finally:
        env.close()


def test_a_blocked_move_stops_at_the_substep_cap():
    env = envs.make("reach", seed=0)
    try:
        env.reset()
        h = env.cfg.block_half
        block = np.array([0.55, 0.0, h])
        env.p.resetBasePositionAndOrientation(env.block, block, (0, 0, 0, 1))
        # the hand at the (static) block's mid-height, 1.5 cm short of its face: a 3 cm move
        # into it cannot be reached, so the physics runs to the cap
        env._place_hand(block - np.array([h + 0.015 + 0.012, 0.0, 0.0]), 0.02, 0.0)
        _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], np.float32))
        assert info["contact"] and info["substeps"] == env.cfg.max_substeps
        assert np.linalg.norm(env.ee_pos() - env.hand_target) > env.cfg.move_tolerance
    finally:
        env.close()


def test_env_set_parses_typed_values():
    got = envs.parse_env_sets("pushing", [
        "move_tolerance=0.001", "max_substeps=50", "shaped_reward=true",
        "workspace_low=0.1,-0.2,0.03", "block_mass=(1,2)", "camera_ypr=none"])
    assert got == {"move_tolerance": 0.001, "max_substeps": 50, "shaped_reward": True,
                   "workspace_low": (0.1, -0.2, 0.03), "block_mass": (1.0, 2.0),
                   "camera_ypr": None}
    env = envs.make("pushing", **got)
    try:
        assert env.cfg.max_substeps == 50 and env.cfg.shaped_reward
    finally:
        env.close()


@pytest.mark.parametrize(("item", "message"), [
    ("no_such_key=1", "unknown pushing option 'no_such_key'; known: action_scale"),
    ("move_tolerance=abc", "takes float"),
    ("max_substeps=1.5", "takes int"),
    ("workspace_low=0.1,0.2", "takes tuple"),
    ("shaped_reward=maybe", "takes bool"),
    ("move_tolerance", "KEY=VALUE"),
])
def test_env_set_errors_are_one_line_and_name_the_known_keys(item, message):
    with pytest.raises(ValueError, match=message) as err:
        envs.parse_env_sets("pushing", [item])
    assert "\n" not in str(err.value)
    if "unknown" in message:
        assert "move_tolerance" in str(err.value) and "block_mass" in str(err.value)


def test_env_set_on_the_commands(capsys):
    from services.cli import main

    for argv in (["envs", "check", "--tasks", "pushing", "--env-set", "bogus=1"],
                 ["local", "--task", "door", "--env-set", "bogus=1"],
                 ["actor", "--task", "picking", "--env-set", "bogus=1"]):
        message = user_error(capsys, argv)
        assert "unknown" in message and "known: " in message, argv
    assert main(["envs", "check", "--tasks", "peg_insertion", "--episodes", "1", "--json",
                 "--env-set", "move_tolerance=0.0005"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["peg_insertion"]
    assert out["env_overrides"] == {"move_tolerance": 0.0005} and out["success_rate"] == 1.0
