"""The robot env against the fake robot (a real `vtt fake-robot` process) over real Zenoh.

Each test connects a `RobotEnv` (through `make_robot_env`, sharing a session with a wire tap
that decodes every EE target actually published) to a fake robot listening on its own
loopback port, scouting off, and checks one behaviour: a full pushing episode that
succeeds, the wrench bias, and each safety rule.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.robot import make_robot_env
from services.robot.link import topic_key
from services.transport import ZenohConfig, open_session
from tests.conftest import free_port
from vtt.envs import ros_msgs
from vtt.envs.robot import RobotConfig
from vtt.envs.robot_safety import MissingTopicError, StaleTopicError

ROOT = Path(__file__).resolve().parents[2]

# what the fake and the env share: a goal topic (the sim randomises the goal), auto reset
BASE = {"reset_mode": "auto", "settle_s": 0.0, "check_stamps": True, "wrench_bias_samples": 5,
        "topics": {"goal_pose": "/goal_pose"}, "namespace": "cell1"}


class FakeRobotProcess:
    def __init__(self, tmp: Path, *extra: str, seed: int = 1):
        self.port = free_port()
        self.config = tmp / f"fake_{self.port}.json"
        self.config.write_text(json.dumps(BASE))
        cmd = [sys.executable, "-m", "services.cli", "fake-robot", "--listen",
               f"tcp/127.0.0.1:{self.port}", "--config", str(self.config), "--seed", str(seed),
               "--image-size", "128", "--encoding", "bgr8", *extra]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"fake robot exited with {self.proc.wait()}")
            if line.startswith("fake-robot ready"):
                return
        raise RuntimeError("fake robot did not become ready")

    def robot_config(self, folder: Path) -> Path:
        """A robot config file (folder/robot.json) whose `zenoh` section reaches this fake."""
        config = json.loads(self.config.read_text())
        config["zenoh"] = {"mode": "client", "connect": [f"tcp/127.0.0.1:{self.port}"],
                           "scouting": False}
        path = folder / "robot.json"
        path.write_text(json.dumps(config))
        return path

    def close(self):
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


class Cell:
    """A session connected to the fake robot, an env on it, and a tap on the target topic."""

    def __init__(self, fake: FakeRobotProcess, prompt=input, **overrides):
        data = json.loads(json.dumps(BASE))
        for key, value in overrides.items():
            if isinstance(value, dict):
                data.setdefault(key, {}).update(value)
            else:
                data[key] = value
        self.cfg = RobotConfig.from_dict(data)
        self.session = open_session(ZenohConfig.loopback_client(fake.port))
        self.targets: list[ros_msgs.Pose] = []
        self._lock = threading.Lock()
        key = topic_key(self.cfg.topics.ee_target, self.cfg.namespace)
        self._tap = self.session.declare_subscriber(key, self._on_target)
        self.env = make_robot_env(self.cfg, session=self.session, operator_prompt=prompt)

    def _on_target(self, sample):
        with self._lock:
            self.targets.append(ros_msgs.decode_pose(sample.payload.to_bytes()))

    def wire(self, settle: float = 0.2) -> list[ros_msgs.Pose]:
        time.sleep(settle)
        with self._lock:
            return list(self.targets)

    def close(self):
        self.env.close()
        self._tap.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def fake(tmp_path_factory):
    proc = FakeRobotProcess(tmp_path_factory.mktemp("fake"))
    yield proc
    proc.close()


@pytest.fixture
def cell_factory(fake):
    cells = []

    def make(prompt=input, **overrides):
        cells.append(Cell(fake, prompt, **overrides))
        return cells[-1]

    yield make
    for c in cells:
        c.close()


def test_a_script_that_never_closes_its_robot_env_still_exits(fake, tmp_path):
    """docs/ROBOT.md's one-liner: an env with a session of its own, no `close()`."""
    path = fake.robot_config(tmp_path)
    code = ("from services.robot import make_robot_env; "
            f"env = make_robot_env({str(path)!r}); obs, info = env.reset(seed=1); "
            "print(env.step(env.expert_action())[1:4])")
    try:
        r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                           text=True, timeout=90)
    except subprocess.TimeoutExpired:
        pytest.fail("the script did not exit: the open Zenoh session held the interpreter")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("(")


def test_scripted_pushing_episode_succeeds_over_zenoh(cell_factory):
    cell = cell_factory()
    env = cell.env
    assert env.task == "pushing" and env.max_episode_steps == 100
    obs, info = env.reset(seed=3)
    assert obs["rgb"].shape == (3, 84, 84) and obs["rgb"].dtype == np.uint8
    assert obs["wrench"].shape == (6,) and obs["wrench"].dtype == np.float32
    # the fake adds a raw sensor offset (-9.9 N in z...); the bias taken at reset removes it
    assert np.abs(obs["wrench"]).max() < 0.5
    assert env.wrench_bias[2] == pytest.approx(-9.9, abs=0.5)
    assert obs["rgb"].std() > 5  # a real rendered scene came through, not a blank frame
    assert info["distance"] > 0.1 and not info["success"]
    total, steps = 0.0, 0
    for steps in range(1, env.max_episode_steps + 1):  # noqa: B007
        obs, reward, terminated, truncated, info = env.step(env.expert_action())
        total += reward
        assert isinstance(info["contact"], bool)
        if terminated or truncated:
            break
    assert terminated and info["success"] and reward == 25.0, (steps, info["distance"])
    assert info["safety_stop"] is None
    sent = cell.wire()
    assert len(sent) == steps and all(p.frame_id == "panda_link0" for p in sent)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))


def test_fake_hand_goes_where_it_is_commanded(cell_factory):
    """Lift, then descend to the pusher's 2 cm height: the hand settles there, no stop.

    The fake's 12-step control period ends with the hand short of or past its target; if
    the fake measured each sim action from anything but the measured hand, that lag
    compounds and the descent ends in the table (a force stop).
    """
    cell = cell_factory()
    env = cell.env
    _, info = env.reset(seed=8)
    xy = info["ee_pos"][:2].copy()
    for z, steps in ((0.09, 5), (0.02, 8)):
        for _ in range(steps):
            goal = np.array([xy[0], xy[1], z])
            action = np.clip((goal - info["ee_pos"]) / env.cfg.action_scale_m, -1, 1)
            _, _, terminated, truncated, info = env.step(action)
            assert info["safety_stop"] is None and not truncated, info["safety_stop"]
        assert abs(info["ee_pos"][2] - z) < 0.004, (z, info["ee_pos"])
    assert info["wrench_norm"] < 5.0  # in free space above the table, not pressing on it


def test_workspace_box_clips_every_target_on_the_wire(cell_factory):
    high_x = 0.56
    cell = cell_factory(safety={"workspace_high": [high_x, 0.25, 0.40]})
    env = cell.env
    env.reset(seed=4)
    clipped = []
    for _ in range(8):
        _, _, _, truncated, info = env.step(np.array([1.0, 0.0, 0.0]))
        clipped.append(info["workspace_clipped"])
    assert any(clipped) and clipped[-1]
    xs = [p.position[0] for p in cell.wire()]
    assert len(xs) == 8 and max(xs) <= high_x + 1e-9
    assert info["ee_pos"][0] <= high_x + 0.01  # and the (sim) robot really stayed inside


def test_per_step_motion_limit(cell_factory):
    cell = cell_factory(action_scale_m=0.05, safety={"max_step_m": 0.01})
    env = cell.env
    _, info = env.reset(seed=5)
    for _ in range(4):
        before = info["ee_pos"]
        _, _, _, _, info = env.step(np.array([1.0, -1.0, 1.0]))
        assert info["step_limited"]
        assert np.linalg.norm(info["target"] - before) <= 0.01 + 1e-9
    sent = cell.wire()
    assert len(sent) == 4
    np.testing.assert_allclose(sent[-1].position, info["target"])


def test_force_limit_ends_episode_and_holds(cell_factory):
    # allow targets below the table so the hand presses into it
    cell = cell_factory(safety={"workspace_low": [0.30, -0.25, -0.05], "force_limit_n": 40.0})
    env = cell.env
    env.reset(seed=6)
    for _ in range(40):
        _, _, terminated, truncated, info = env.step(np.array([0.0, 0.0, -1.0]))
        if truncated:
            break
    assert truncated and not terminated
    assert "force" in info["safety_stop"] and info["wrench_norm"] > 40.0
    hold = cell.wire()[-1]  # the last command is the measured pose: stop where you are
    np.testing.assert_allclose(hold.position, info["ee_pos"])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))
    obs, _ = env.reset(seed=7)  # and the cell recovers with a reset
    assert np.abs(obs["wrench"]).max() < 0.5


def test_operator_reset_drives_home_then_asks(cell_factory):
    prompts, answers = [], ["", "q"]
    home = [0.45, 0.05, 0.15]
    cell = cell_factory(lambda text: prompts.append(text) or answers[len(prompts) - 1],
                        reset_mode="operator", home_position=home)
    _, info = cell.env.reset()
    assert len(prompts) == 1 and "Enter" in prompts[0]
    assert np.linalg.norm(info["ee_pos"] - home) < cell.cfg.home_tolerance_m + 0.005
    sent = cell.wire()
    assert len(sent) >= 2  # homing went in bounded steps
    steps = np.diff([p.position for p in sent], axis=0)
    assert np.linalg.norm(steps, axis=1).max() <= 2 * cell.cfg.safety.max_step_m
    with pytest.raises(KeyboardInterrupt):  # the operator answers q: the run stops
        cell.env.reset()


def test_stale_topic_stops_and_raises(tmp_path):
    fake = FakeRobotProcess(tmp_path, "--stall", "/ft_sensor/wrench", "--stall-after", "3")
    cell = Cell(fake, safety={"stale_timeout_s": 0.5})
    try:
        env = cell.env
        env.reset(seed=2)
        for _ in range(3):
            *_, info = env.step(np.array([0.2, 0.0, 0.0]))
        with pytest.raises(StaleTopicError, match="/ft_sensor/wrench"):
            env.step(np.array([0.2, 0.0, 0.0]))
        sent = cell.wire()
        assert len(sent) == 5  # 4 commands then the hold at the last measured pose
        np.testing.assert_allclose(sent[-1].position, info["ee_pos"])
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(3))
        # the watchdog also fires at reset, before any command, while the topic is silent
        time.sleep(0.6)
        with pytest.raises(StaleTopicError, match="not heard"):
            env.reset()
        assert len(cell.wire()) == 6  # only another hold
    finally:
        cell.close()
        fake.close()


def test_missing_topic_at_start_sends_nothing(tmp_path):
    fake = FakeRobotProcess(tmp_path, "--drop", "/object_pose")
    cell = Cell(fake, safety={"start_timeout_s": 1.0})
    try:
        t0 = time.monotonic()
        with pytest.raises(MissingTopicError, match="/object_pose"):
            cell.env.reset()
        assert 1.0 <= time.monotonic() - t0 < 5.0
        assert cell.wire() == [] and cell.env.commands_sent == 0
    finally:
        cell.close()
        fake.close()


@pytest.mark.slow
def test_scripted_pusher_solves_most_seeds(cell_factory):
    """20 seeds through the whole robot path; prints the success count and env steps/s.

    No episode may end on a safety stop: a fake that mistranslates targets (it once measured
    each sim action from the previous hand target, not the measured hand, and drove the
    fingers into the table) shows up here as force stops.
    """
    env = cell_factory().env
    wins, steps, t0 = 0, 0, time.perf_counter()
    for seed in range(20):
        env.reset(seed=seed)
        for _ in range(env.max_episode_steps):
            _, _, terminated, truncated, info = env.step(env.expert_action())
            steps += 1
            if terminated or truncated:
                break
        assert info["safety_stop"] is None, (seed, info["safety_stop"])
        wins += info["success"]
    rate = steps / (time.perf_counter() - t0)
    print(f"robot path: {wins}/20 seeds solved, {steps} steps, {rate:.0f} env steps/s (with resets)")
    assert wins >= 16


def test_the_robot_actor_records_demonstrations_against_the_fake(fake, tmp_path):
    """`vtt actor --env robot --record DIR`: the scripted pusher's episodes over Zenoh, in the
    same demonstration format as the sim's, read back whole."""
    from services.data.demos import read_demos

    path = fake.robot_config(tmp_path)
    out = tmp_path / "robot_demos"
    r = subprocess.run([sys.executable, "-m", "services.cli", "actor", "--env", "robot",
                        "--task", "pushing", "--robot-config", str(path), "--record", str(out),
                        "--record-episodes", "2", "--seed", "3", "--metrics-port", "-1",
                        "--json"], cwd=ROOT, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 2 and summary["source"]["env"] == "robot"
    manifest, chunks = read_demos(out)
    assert manifest["task"] == "pushing" and manifest["policy"] == "scripted"
    assert [e["seed"] for e in manifest["episodes"]] == [3, 4]
    for k, record in enumerate(manifest["episodes"]):
        mine = [c for c in chunks if c.episode_id == k]
        assert sum(c.num_steps for c in mine) == record["length"] <= 100
        assert mine[0].rgb0.shape == (3, 84, 84) and mine[-1].ends_episode
        rewards = np.concatenate([c.reward for c in mine])
        assert record["return"] == pytest.approx(float(rewards.sum()), abs=1e-3)
        assert record["success"] == (record["end"] == "success")
        if record["success"]:
            assert rewards[-1] == 25.0
