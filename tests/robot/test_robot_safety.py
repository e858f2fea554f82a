"""The robot's safety rules and config as pure logic (the live versions are in test_robot_fake)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.robot import load_robot_config
from services.robot.link import topic_key
from vtt.envs.robot import ImageConfig, RobotConfig, crop_and_resize
from vtt.envs.robot_safety import (
    SafetyConfig,
    clip_to_box,
    limit_step,
    safe_target,
    stale_topics,
    wrench_violation,
)


def test_limit_step_caps_the_euclidean_displacement():
    cur = np.array([0.5, 0.0, 0.2])
    target, limited = limit_step(cur, cur + [0.03, 0.04, 0.0], 0.01)
    assert limited and np.linalg.norm(target - cur) == pytest.approx(0.01)
    np.testing.assert_allclose((target - cur) / 0.01, [0.6, 0.8, 0.0])  # same direction
    small, limited = limit_step(cur, cur + [0.001, 0, 0], 0.01)
    assert not limited and np.allclose(small, cur + [0.001, 0, 0])


def test_clip_to_box_and_safe_target_order():
    cfg = SafetyConfig(workspace_low=[0.3, -0.2, 0.05], workspace_high=[0.6, 0.2, 0.3], max_step_m=0.05)
    clipped, changed = clip_to_box([0.7, -0.5, 0.1], cfg.workspace_low, cfg.workspace_high)
    assert changed and clipped.tolist() == [0.6, -0.2, 0.1]
    # the step is limited first, then boxed: the result is always inside the box
    target, flags = safe_target([0.59, 0.0, 0.06], [0.9, 0.0, -0.2], cfg)
    assert flags == {"step_limited": True, "workspace_clipped": True}
    assert np.all(target >= cfg.workspace_low) and np.all(target <= cfg.workspace_high)
    assert np.linalg.norm(target - [0.59, 0.0, 0.06]) <= 0.05 + 1e-12


def test_wrench_violation_thresholds():
    cfg = SafetyConfig(force_limit_n=20.0, torque_limit_nm=2.0)
    assert wrench_violation([10, 10, 10, 0, 0, 0], cfg) is None  # |F| = 17.3
    assert "force" in wrench_violation([15, 15, 0, 0, 0, 0], cfg)  # |F| = 21.2
    assert "torque" in wrench_violation([0, 0, 0, 1.5, 1.5, 0], cfg)


def test_stale_topics_lists_silent_and_never_heard():
    assert stale_topics({"/a": 9.8, "/b": 9.0, "/c": None}, now=10.0, timeout=0.5) == ["/b", "/c"]
    assert stale_topics({"/a": 9.8}, now=10.0, timeout=0.5) == []


def test_bad_safety_and_robot_configs_are_refused():
    with pytest.raises(ValueError, match="low < high"):
        SafetyConfig(workspace_low=[0.5, 0, 0], workspace_high=[0.4, 1, 1])
    with pytest.raises(ValueError, match="max_step_m"):
        SafetyConfig(max_step_m=0.0)
    with pytest.raises(ValueError, match="reset_mode"):
        RobotConfig(reset_mode="magic")
    with pytest.raises(ValueError, match="unknown robot.safety config key"):
        RobotConfig.from_dict({"safety": {"force_limit": 3}})
    with pytest.raises(ValueError, match="leading|starting"):
        RobotConfig.from_dict({"topics": {"image": "camera/image"}})


def test_config_file_round_trip_and_example(tmp_path):
    cfg = RobotConfig.from_dict({"namespace": "franka1", "safety": {"force_limit_n": 12.0},
                                 "image": {"crop": [10, 0, 100, 100]}})
    path = tmp_path / "robot.json"
    path.write_text(json.dumps({**cfg.to_dict(), "zenoh": {"connect": ["tcp/127.0.0.1:1"]}}))
    loaded, zenoh_section = load_robot_config(path)
    assert loaded == cfg and loaded.safety.force_limit_n == 12.0
    assert zenoh_section == {"connect": ["tcp/127.0.0.1:1"]}
    example, _ = load_robot_config("deploy/robot/franka_pushing.json")
    assert example.max_episode_steps == 100 and example.task == "pushing"


def test_topic_keys_follow_zenoh_bridge_ros2dds():
    assert topic_key("/camera/color/image_raw") == "camera/color/image_raw"
    assert topic_key("/camera/color/image_raw", "/franka1") == "franka1/camera/color/image_raw"
    assert topic_key("/tf", "robot/") == "robot/tf"
    with pytest.raises(ValueError):
        topic_key("/a/*")


def test_crop_and_resize():
    img = np.zeros((120, 160, 3), np.uint8)
    img[:, 20:140] = 255  # a white centre band 120 wide
    out = crop_and_resize(img, ImageConfig(crop=None, size=84))
    assert out.shape == (3, 84, 84) and out.dtype == np.uint8
    assert out.min() == 255  # centre square crop is entirely inside the band
    boxed = crop_and_resize(img, ImageConfig(crop=[0, 0, 40, 40], size=84))
    assert boxed[:, :, :30].max() == 0 and boxed[:, :, -20:].min() == 255
    with pytest.raises(ValueError, match="does not fit"):
        crop_and_resize(img, ImageConfig(crop=[150, 0, 40, 40]))
