"""Injected sensor faults (vtt/faults.py) in a real PyBullet env: each changes what it should,
from `fault_start` on, and leaves the contact label and the poses true."""

from __future__ import annotations

import numpy as np
import pytest

from vtt import envs
from vtt.envs import parse_env_sets
from vtt.faults import FAULTS

START = 2


def _episodes(fault, episodes=2, steps=4):
    """(obs, info) per step of `episodes` episodes, faulty env beside a clean one, same seeds
    and actions."""
    kw = dict(max_episode_steps=20, move_tolerance=1e-3)
    faulty = envs.make("reach", seed=0, fault=fault, fault_start=START, **kw)
    clean = envs.make("reach", seed=0, **kw)
    out = []
    try:
        for ep in range(episodes):
            pairs = [(faulty.reset(seed=ep), clean.reset(seed=ep))]
            for t in range(steps):
                a = np.array([np.cos(t), np.sin(t), -0.3], np.float32)
                pairs.append((faulty.step(a)[::4], clean.step(a)[::4]))
            out.append(pairs)
    finally:
        faulty.close()
        clean.close()
    return out


@pytest.mark.parametrize("fault", FAULTS)
def test_each_fault_acts_from_its_start_on(fault):
    runs = _episodes(fault)
    for ep, pairs in enumerate(runs):
        for t, ((fo, finfo), (co, cinfo)) in enumerate(pairs):
            assert finfo["contact"] == cinfo["contact"]
            np.testing.assert_allclose(finfo["ee_pos"], cinfo["ee_pos"], atol=1e-9)
            rgb_same = np.array_equal(fo["rgb"], co["rgb"])
            wrench_same = np.allclose(fo["wrench"], co["wrench"])
            if t < START:
                assert rgb_same and wrench_same, (fault, t)
                continue
            image_fault = fault in ("frozen", "swapped", "occluded", "camera_offset")
            assert rgb_same != image_fault, (fault, ep, t)
            if fault == "frozen":
                np.testing.assert_array_equal(fo["rgb"], pairs[START - 1][1][0]["rgb"])
            elif fault == "swapped" and ep == 1:  # the previous episode's frame of this step
                np.testing.assert_array_equal(fo["rgb"], runs[0][t][1][0]["rgb"])
            elif fault == "occluded":
                assert fo["rgb"][:, 42, 42].sum() == 0
            elif fault == "drift":
                np.testing.assert_allclose(fo["wrench"][:3] - co["wrench"][:3],
                                           0.5 * (t - START + 1), rtol=1e-4)
            elif fault == "dropout":
                assert not fo["wrench"].any()
            elif fault == "delayed":  # the default delay of 5 reaches back to the reset frame
                np.testing.assert_array_equal(fo["wrench"], pairs[0][1][0]["wrench"])


def test_bad_fault_options_are_one_line_errors():
    assert parse_env_sets("pushing", ["fault=frozen", "fault_start=5"]) == {
        "fault": "frozen", "fault_start": 5}
    for kw, match in (({"fault": "blurry"}, "unknown fault 'blurry'"),
                      ({"fault": "drift", "fault_start": -1}, "fault_start"),
                      ({"fault": "occluded", "fault_level": 2.0}, "fraction")):
        with pytest.raises(ValueError, match=match) as err:
            envs.make("reach", **kw)
        assert "\n" not in str(err.value)
