"""The learner's TensorBoard events and evaluation videos, read back with TensorBoard's own
reader and decoded with PyAV: tags, steps, frame counts."""

from __future__ import annotations

import threading

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from services.builder import agent_config
from vtt.agent import random_batch
from vtt.learning.learner import LatestWeights, ScheduleConfig, SlacLearner
from vtt.learning.video import read_mp4

EPISODE_STEPS = 12


def _train(tmp_path, **cfg):
    agent_cfg = agent_config("tiny", "vtt", "reach")
    rng = np.random.default_rng(0)

    def batches(kind, stop):
        size = agent_cfg.sac.batch_size if kind == "sac" else agent_cfg.latent.batch_size
        return random_batch(size, agent_cfg.seq_len, agent_cfg.action_dim, rng)

    schedule = ScheduleConfig(**{
        "task": "reach", "run_dir": str(tmp_path), "min_env_steps": 10, "pretrain_updates": 2,
        "max_updates": 4, "eval_every_steps": 0, "eval_episodes": 2, "eval_workers": 1,
        "train_log_every": 2, "video_episodes": 1,
        "env_overrides": {"max_episode_steps": EPISODE_STEPS}, **cfg})
    learner = SlacLearner(schedule, agent_cfg, batches=batches, publisher=LatestWeights())
    learner.observe_replay_steps(40, resident=35)
    learner.run(threading.Event())
    recorded = [r["length"] for r in learner.last_eval_answer["recordings"]]
    learner.close()
    return learner, recorded


def test_the_learner_writes_losses_speed_replay_eval_image_and_video_events(tmp_path):
    learner, recorded = _train(tmp_path)
    acc = EventAccumulator(str(tmp_path), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    tags = acc.Tags()
    for tag in ("model/total", "model/kld", "model/image", "model/reward", "sac/critic",
                "sac/actor", "sac/alpha", "sac/entropy", "alignment/align",
                "speed/iterations_per_s", "speed/updates_per_s", "replay/steps",
                "replay/env_steps", "eval/success_rate", "eval/mean_return", "eval/video_s",
                "eval/events_s"):
        assert tag in tags["scalars"], tag
    assert {"eval/reconstruction", "eval/video/ep0"} <= set(tags["images"])
    # every point at the run's env steps; 2 pre-training + 4 iterations -> 3 rows of 2 updates
    assert [e.step for e in acc.Scalars("model/total")] == [40, 40, 40]
    assert [e.step for e in acc.Scalars("sac/alpha")] == [40, 40]
    assert acc.Scalars("replay/steps")[-1].value == 35
    success = acc.Scalars("eval/success_rate")
    assert [e.step for e in success] == [40]
    assert success[0].value == learner.last_eval["success_rate"]
    gif = acc.Images("eval/video/ep0")[0]
    assert gif.step == 40 and gif.encoded_image_string[:3] == b"GIF"
    recon = acc.Images("eval/reconstruction")[0]
    assert recon.width == 9 * 84 * 2 and recon.height == 2 * 84 * 2  # S+1 frames over 2 rows

    (video,) = sorted((tmp_path / "videos").glob("*.mp4"))
    assert video.name == "eval-00000040-ep0.mp4"
    frames = read_mp4(video)
    assert len(frames) == recorded[0] + 1  # after the reset and after each step
    assert frames.shape[1] % 2 == 0 and frames.shape[2] % 2 == 0


def test_tensorboard_off_leaves_none_and_vtt_eval_video_records_any_checkpoint(tmp_path,
                                                                               capsys):
    import json

    from services.cli import main

    run = tmp_path / "run"
    _, recorded = _train(run, tensorboard=False, video_episodes=0, max_updates=1)
    assert recorded == []  # neither a video nor a reconstruction to record
    assert not list(run.glob("events.out.tfevents.*")) and not (run / "videos").exists()
    assert (run / "eval.csv").exists()

    out = tmp_path / "clips"
    assert main(["eval", str(run), "--episodes", "3", "--eval-workers", "1",
                 "--video", str(out), "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [p.rsplit("/", 1)[-1] for p in got["videos"]] == ["reach-ep0.mp4", "reach-ep1.mp4"]
    for path, record in zip(got["videos"], got["episode_records"], strict=False):
        assert len(read_mp4(path)) == record["length"] + 1
