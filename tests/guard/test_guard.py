"""The guard's score, smoothing, rule and calibration (vtt/guard.py), the policy's heads, and
one-line errors for what a user gets wrong. The hold itself: tests/robot/test_robot_guard.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.guard.guard_support import constant_actor, fit_alignment, tiny_config
from vtt.acting import ActorCore, ChunkList
from vtt.envs.robot import RobotConfig
from vtt.guard import (
    FROZEN_REASON,
    STOP_REASON,
    Guard,
    GuardConfig,
    GuardError,
    calibrate,
    check_fusion,
    first_trip,
    load_calibration,
    same_frame_runs,
    save_calibration,
    smooth,
    step_scores,
)
from vtt.policy import Policy


def two_scenes(n: int = 4):
    """Frames of two scenes told apart by the image (bright or dark) and by the wrench
    (+50 N or -50 N on z), with a little noise."""
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 40, (2 * n, 3, 84, 84), dtype=np.uint8)
    rgb[:n] += 200
    wrench = rng.normal(0, 2.0, (2 * n, 6)).astype(np.float32)
    wrench[:n, 2] += 50.0
    wrench[n:, 2] -= 50.0
    return rgb, wrench, np.repeat([0, 1], n)


def test_score_is_in_unit_interval_and_tells_aligned_from_swapped_pairs():
    cfg = tiny_config()
    rgb, wrench, group = two_scenes()
    weights = fit_alignment(cfg, rgb, wrench, group, steps=40)
    policy = Policy(cfg, num_envs=len(rgb))
    policy.load_weights(weights | constant_actor(cfg, [0.0, 0.0, 0.0]))
    policy.act({"rgb": rgb, "wrench": wrench}, explore=False)
    aligned = step_scores(policy.heads()[0])
    swapped = np.concatenate([wrench[len(rgb) // 2:], wrench[:len(rgb) // 2]])
    policy.act({"rgb": rgb, "wrench": swapped}, explore=False)
    misaligned = step_scores(policy.heads()[0])
    for s in (aligned, misaligned):
        assert s.shape == (len(rgb),) and np.all((s >= 0) & (s <= 1))
    assert aligned.max() < 0.3 < 0.7 < misaligned.min(), (aligned, misaligned)
    with_contact = step_scores(policy.heads()[0], policy.heads()[1], np.ones(len(rgb)), 0.5)
    assert np.all((with_contact >= 0) & (with_contact <= 1))


def test_fusions_without_an_alignment_head_report_none_and_refuse_the_guard():
    for fusion in ("concat", "poe"):
        cfg = tiny_config(fusion)
        policy = Policy(cfg)
        policy.act({"rgb": np.zeros((1, 3, 84, 84), np.uint8),
                    "wrench": np.zeros((1, 6), np.float32)}, explore=False)
        assert policy.heads() is None
        with pytest.raises(GuardError, match=f"fusion '{fusion}' has none") as err:
            check_fusion(fusion)
        assert "\n" not in str(err.value)
        with pytest.raises(GuardError, match="alignment head"):
            ActorCore([], cfg, ChunkList(), guard=GuardConfig(threshold=0.5))
    check_fusion("vtt")
    check_fusion("mult")


@pytest.mark.parametrize("bad", [0.0, 1.0, 1.5, -0.1, float("nan"), "0.5", True])
def test_a_bad_threshold_is_a_one_line_error(bad):
    with pytest.raises(GuardError, match="threshold must be a number in \\(0, 1\\)") as err:
        GuardConfig(threshold=bad)
    assert "\n" not in str(err.value)


def test_bad_guard_configs_and_calibration_files_are_one_line_errors(tmp_path):
    for kwargs, match in (({"k": 0}, "k and window"), ({"window": 0}, "k and window"),
                          ({"contact_weight": 2.0}, "contact_weight"),
                          ({"calibration": str(tmp_path / "none.json")}, "does not exist")):
        with pytest.raises(GuardError, match=match):
            GuardConfig(**kwargs)
    (tmp_path / "junk.json").write_text("{")
    (tmp_path / "other.json").write_text(json.dumps({"threshold": 0.5}))
    for name, match in (("junk.json", "not readable JSON"), ("other.json", "not a guard")):
        with pytest.raises(GuardError, match=match):
            load_calibration(tmp_path / name)
    with pytest.raises(ValueError, match="unknown guard config key"):
        RobotConfig.from_dict({"guard": {"threshhold": 0.5}})
    with pytest.raises(GuardError, match="threshold must be"):
        RobotConfig.from_dict({"guard": {"threshold": 3}})


def test_smoothing_rule_and_calibration():
    np.testing.assert_allclose(smooth([0, 1, 1, 1], 2), [0, 0.5, 1, 1])
    assert first_trip([0.9, 0.9, 0.1, 0.9, 0.9, 0.9], 0.5, 3) == 5
    assert first_trip([0.9, 0.9, 0.9], 0.5, 3, start=3) is None
    rng = np.random.default_rng(1)
    clean = [rng.uniform(0.0, 0.4, 200) for _ in range(10)]
    rec = calibrate(clean, false_alarm_rate=0.01, k=3, window=2)
    assert 0.0 < rec["threshold"] < 0.4 and rec["calibration_alarm_rate"] <= 0.01
    assert rec["steps"] == 2000 and rec["k"] == 3 and rec["window"] == 2
    strict = calibrate(clean, false_alarm_rate=1e-4, k=3, window=2)
    assert strict["threshold"] >= rec["threshold"]
    with pytest.raises(GuardError, match="false-alarm rate"):
        calibrate(clean, 0.0, 3, 2)


def test_calibration_file_round_trip_arms_a_guard(tmp_path):
    path = tmp_path / "guard.json"
    save_calibration(path, {"threshold": 0.62, "k": 4, "window": 3, "contact_weight": 0.25})
    cfg = GuardConfig(calibration=str(path))
    assert cfg.armed and (cfg.threshold, cfg.k, cfg.window, cfg.contact_weight) == (0.62, 4, 3,
                                                                                     0.25)
    assert GuardConfig(calibration=str(path), k=7).k == 7  # the robot config's K wins
    assert cfg.frozen_k == 0  # a file without the frozen-image rule leaves it off
    save_calibration(path, {"threshold": 0.62, "k": 4, "window": 3, "frozen_k": 6})
    assert GuardConfig(calibration=str(path)).frozen_k == 6
    assert GuardConfig(calibration=str(path), frozen_k=0).frozen_k == 0
    robot = RobotConfig.from_dict({"guard": {"calibration": str(path)}})
    assert robot.guard.threshold == 0.62
    assert not RobotConfig().guard.armed


def test_guard_trips_after_k_smoothed_steps_and_resets_per_env():
    g = Guard(GuardConfig(threshold=0.5, k=3, window=2), num_envs=2)
    high, low = -4.0, 4.0  # align logits: P(aligned) ~ 0.02 and ~ 0.98
    trips = [g.update(np.array([high, low]))[1] for _ in range(3)]
    assert trips == [[False, False], [False, False], [True, False]]
    g.reset(0)
    assert g.update(np.array([high, low]))[1] == [False, False]
    unarmed = Guard(GuardConfig(), 1)
    assert not any(unarmed.update(np.array([high]))[1][0] for _ in range(10))
    assert g.reason == [None, None]
    g.update(np.array([high, low]))
    assert g.update(np.array([high, low]))[1] == [True, False]
    assert g.reason == [STOP_REASON, None]


def test_the_frozen_image_rule_trips_after_k_repeated_frames_whatever_the_score():
    """Env 0's camera repeats a frame, env 1's changes one pixel a step; the score says
    aligned throughout and no threshold is set. Env 0 trips on its k-th repeat, for reason
    frozen_image; a reset starts the count again; frozen_k 0 never trips."""
    k, aligned = 3, np.array([6.0, 6.0])
    rng = np.random.default_rng(0)
    still = rng.integers(0, 255, (84, 84, 3), dtype=np.uint8)
    g = Guard(GuardConfig(frozen_k=k), num_envs=2)
    assert GuardConfig(frozen_k=k).active and not GuardConfig(frozen_k=k).armed
    trips = []
    for t in range(k + 1):
        moving = still.copy()
        moving[0, 0, 0] = t
        trips.append(g.update(aligned, frames=[still, moving])[1])
    assert trips == [[False, False]] * k + [[True, False]]
    assert g.reason == [FROZEN_REASON, None] and g.same == [k, 0]
    g.reset(0)
    assert g.update(aligned, frames=[still, still])[1] == [False, False]
    off = Guard(GuardConfig(), 1)
    assert not any(off.update(aligned[:1], frames=[still])[1][0] for _ in range(10))
    np.testing.assert_array_equal(same_frame_runs([False, True, True, False, True]),
                                  [0, 1, 2, 0, 1])
    for bad in (-1, True, 1.5):
        with pytest.raises(GuardError, match="frozen_k must be an integer"):
            GuardConfig(frozen_k=bad)
    assert RobotConfig.from_dict({"guard": {"frozen_k": 4}}).guard.frozen_k == 4


def test_bench_guard_splits_the_auc_by_whether_the_hand_touches():
    """A fault the score sees only at contact: the touching steps' AUC is 1, the free steps'
    chance, and the share of touching steps is what the episodes hold."""
    import numpy as np

    from bench.guard import fault_figures

    contact = np.array([0.0] * 10 + [1.0] * 10)
    rng = np.random.default_rng(0)

    def episode(align):
        return {"align": align, "contact_logit": np.zeros(20), "contact": contact,
                "length": 20}

    clean = [episode(rng.normal(3.0, 0.5, 20)) for _ in range(4)]
    faulty = []
    for _ in range(4):
        align = rng.normal(3.0, 0.5, 20)
        align[10:] = -3.0  # misaligned only where the hand touches
        faulty.append(episode(align))
    r = fault_figures(clean, faulty, start=0, threshold=0.5, k=3, window=1)
    assert r["auc_step_touching"] == 1.0
    assert 0.3 < r["auc_step_free"] < 0.7
    assert r["touching_share"] == 0.5


def test_bench_guard_counts_the_frozen_image_rule_beside_the_score():
    """Faulty episodes repeat their frame from step 10 on, clean ones never do; the score
    sees nothing. The frozen rule detects every faulty episode k steps after the start, and
    `detected_any` counts either rule."""
    from bench.guard import fault_figures

    rng = np.random.default_rng(3)

    def episode(same):
        return {"align": rng.normal(3.0, 0.3, 30), "contact_logit": np.zeros(30),
                "contact": np.zeros(30), "same_frame": np.asarray(same, bool), "length": 30}

    clean = [episode([False] * 30) for _ in range(4)]
    faulty = [episode([False] * 10 + [True] * 20) for _ in range(4)]
    r = fault_figures(clean, faulty, start=10, threshold=0.9, k=3, window=2, frozen_k=4)
    assert r["detected"] == 0.0 and r["frozen_detected"] == 1.0 and r["detected_any"] == 1.0
    assert r["frozen_delay_steps"] == 3.0  # step 13 holds the 4th repeat
    off = fault_figures(clean, faulty, start=10, threshold=0.9, k=3, window=2)
    assert off["frozen_detected"] is None and off["detected_any"] == 0.0


def test_bench_guard_with_a_contact_weight_sees_what_only_the_contact_head_sees():
    """A fault that leaves the alignment logit as on clean steps but turns the contact head
    against the measured contact (a wrench dropout while touching): chance without the
    contact term, found and tripped with it."""
    import numpy as np

    from bench.guard import fault_figures

    rng = np.random.default_rng(1)
    contact = np.ones(30)

    def episode(contact_logit):
        return {"align": rng.normal(0.0, 0.3, 30), "contact_logit": contact_logit,
                "contact": contact, "length": 30}

    clean = [episode(np.full(30, 4.0)) for _ in range(4)]
    faulty = [episode(np.r_[np.full(10, 4.0), np.full(20, -4.0)]) for _ in range(4)]
    plain = fault_figures(clean, faulty, start=10, threshold=0.9, k=3, window=2)
    weighted = fault_figures(clean, faulty, start=10, threshold=0.6, k=3, window=2,
                             weight=0.5)
    assert 0.3 < plain["auc"] < 0.7 and plain["detected"] == 0.0
    assert weighted["auc"] == 1.0 and weighted["detected"] == 1.0
    assert weighted["auc_align_only"] == plain["auc"]


def test_a_two_sided_band_counts_scores_below_low_too(tmp_path):
    """Calibrated two-sided, the band's both ends keep the false-alarm budget on clean
    scores, and a fault that drives the score *down* trips it (one-sided, it never would)."""
    rng = np.random.default_rng(2)
    clean = [rng.uniform(0.3, 0.6, 200) for _ in range(10)]
    one = calibrate(clean, false_alarm_rate=0.01, k=3, window=2)
    two = calibrate(clean, false_alarm_rate=0.01, k=3, window=2, two_sided=True)
    assert one["low"] is None and 0.3 < two["low"] < two["threshold"] < 0.6
    assert two["threshold"] >= one["threshold"]  # half the rate on the high side
    assert two["calibration_alarm_rate"] <= 0.01
    sure = [0.45] * 10 + [0.05] * 10  # the fault makes the head surer of alignment
    assert first_trip(smooth(sure, 2), one["threshold"], 3) is None
    assert first_trip(smooth(sure, 2), two["threshold"], 3, low=two["low"]) is not None
    path = tmp_path / "band.json"
    save_calibration(path, two)
    g = Guard(GuardConfig(calibration=str(path)), num_envs=1)
    assert g.cfg.low == two["low"]
    surest = 6.0  # align logit: score 1 - P(aligned) ~ 0.002, below the band
    assert [g.update(np.array([surest]))[1][0] for _ in range(3)][-1]
    with pytest.raises(GuardError, match="low must be below the threshold"):
        GuardConfig(threshold=0.4, low=0.5)


@pytest.mark.parametrize("step, warned", [("shared", True), ("own", False)])
def test_calibrating_a_head_trained_the_shared_way_warns(step, warned, tmp_path, capsys):
    """`vtt guard calibrate` says when the checkpoint's alignment head was trained with the
    shared step (at chance on every run measured), and still calibrates it."""
    from services.cli import main
    from vtt.agent import SlacAgent
    from vtt.config import to_dict
    from vtt.learning.checkpoint import save_checkpoint

    cfg = tiny_config()
    cfg.action_dim, cfg.alignment_step = 3, step
    save_checkpoint(tmp_path / "checkpoints", {
        "agent": SlacAgent(cfg).state_dict(), "config": to_dict(cfg),
        "learner": {"task": "reach", "env_overrides": {}}, "counters": {"learner_step": 1}})
    assert main(["guard", "calibrate", "--checkpoint", str(tmp_path), "--episodes", "1",
                 "--max-steps", "6", "--json"]) == 0
    captured = capsys.readouterr()
    assert ("alignment_step=shared" in captured.err) == warned
    record = json.loads(captured.out.strip().splitlines()[-1])
    assert record["steps"] > 0
    # the frozen-image rule's clean alarms were counted; any at all leave it off
    assert record["frozen_k"] == (5 if record["frozen_alarm_rate"] == 0 else 0)
    assert ("frozen-image rule (k=5) would fire" in captured.err) == (record["frozen_k"] == 0)
    assert load_calibration(tmp_path / "guard.json")["frozen_k"] == record["frozen_k"]
