"""`services.run_spec`: every role's config of a run, each shared value derived once, in both modes."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.builder import agent_config
from services.run_spec import RUN, LocalConfig, RunSpec, eval_seed, replay_pacing


def test_the_three_role_configs_agree_on_what_they_share(tmp_path):
    cfg = LocalConfig(task="pushing", seed=4, env_steps=3000, min_env_steps=700,
                      updates_per_step=0.5, num_envs=3, chunk_steps=8, eval_episodes=7,
                      env_overrides={"max_episode_steps": 60}, minutes=2.5)
    agent = agent_config("tiny", "vtt", "pushing")
    spec = RunSpec.local(cfg, agent, tmp_path)
    assert spec.agent is agent and spec.minutes == 2.5
    assert spec.replay.run == spec.learner.run == spec.actor.run == RUN
    # the task too: chunks and a demonstration set of another task are refused
    assert spec.replay.task == "pushing" and spec.replay.action_dim == agent.action_dim
    assert spec.replay.seq_len == agent.seq_len
    paced = replay_pacing(agent, 0.5, 700, 8 * 3)  # an insert: a chunk from every env at once
    assert {k: getattr(spec.replay, k) for k in paced} == paced
    assert spec.replay.capacity_steps == 3000 and spec.replay.seed == 4
    assert Path(spec.replay.data_dir) == tmp_path / "replay"
    assert spec.learner.task == spec.actor.task == "pushing"
    assert spec.learner.run_dir == str(tmp_path) and spec.learner.min_env_steps == 700
    assert spec.learner.eval_seed == eval_seed(4) and spec.learner.eval_episodes == 7
    assert spec.learner.env_overrides == spec.actor.env_overrides == {"max_episode_steps": 60}
    assert spec.actor.num_envs == 3 and spec.actor.chunk_steps == 8 and spec.actor.seed == 4


def test_replay_capacity_and_persistence_follow_the_knobs(tmp_path):
    agent = agent_config("tiny", "vtt", "reach")
    small = RunSpec.local(LocalConfig(env_steps=200, persist_replay=False), agent, tmp_path)
    assert small.replay.capacity_steps == 1000 and small.replay.data_dir is None
    big = RunSpec.local(LocalConfig(env_steps=10**9), agent, tmp_path)
    assert big.replay.capacity_steps == 100_000
    given = RunSpec.local(LocalConfig(replay_capacity=5000), agent, tmp_path)
    assert given.replay.capacity_steps == 5000


def _vtt_parser():
    from services import cli

    return cli.build_parser(cli.discover())


def test_each_process_builds_the_config_the_distributed_spec_holds(tmp_path):
    """`vtt up`'s spec -> each role's argv -> the real `vtt` parser -> the role's config: the
    very config the spec holds, and the agent config the learner and the actors rebuild."""
    from services import cli
    from services.builder import CHUNK_STEPS, parse_overrides
    from services.commands import actor, learner, replay
    from services.launch.up import UpConfig

    up = UpConfig(task="pushing", preset="tiny", fusion="concat", overrides=["sac.lr=0.001"],
                  actors=3, num_envs=2, seed=5, min_env_steps=300, pretrain_updates=7,
                  updates_per_step=0.5, eval_every_steps=900, eval_episodes=3, run="upx",
                  tensorboard=False, video_episodes=1)
    agent = agent_config("tiny", "concat", "pushing", seed=5,
                         overrides=parse_overrides(up.overrides))
    spec = RunSpec.distributed(up, agent, tmp_path, random_steps_each=100, seed_stream=42)
    parser, connect = _vtt_parser(), ["tcp/127.0.0.1:7999"]
    flags = ["--fusion", "concat", "--preset", "tiny", "--set", "sac.lr=0.001"]

    paced = replay_pacing(agent, 0.5, 300, CHUNK_STEPS * 2 * 3)  # every env of every actor
    assert {k: getattr(spec.replay, k) for k in paced} == paced
    assert spec.replay.seq_len == agent.seq_len and spec.replay.task == "pushing"
    assert spec.learner.eval_seed == eval_seed(5) and spec.learner.run_dir == str(
        tmp_path / "learner")
    assert (spec.learner.tensorboard, spec.learner.video_episodes) == (False, 1)
    assert [a.actor_id for a in spec.actors] == ["a0", "a1", "a2"]
    assert [a.seed for a in spec.actors] == [500, 501, 502]
    assert {a.seed_stream for a in spec.actors} == {42}
    assert {a.random_steps for a in spec.actors} == {100}
    assert {spec.replay.run, spec.learner.run, *(a.run for a in spec.actors)} == {"upx"}

    assert replay.config(cli.parse(parser, replay.argv(spec.replay, connect))) == spec.replay
    args = cli.parse(parser, learner.argv(spec.learner, flags, 5, connect))
    assert learner.config(args, spec.learner.run_dir, spec.learner.resume) == spec.learner
    assert agent_config(args.preset, args.fusion, args.task, seed=args.seed,
                        overrides=parse_overrides(args.overrides)) == agent
    for a in spec.actors:
        args = cli.parse(parser, actor.argv(a, flags, connect))
        assert actor.config(args) == a
        assert agent_config(args.preset, args.fusion, args.task,
                            overrides=parse_overrides(args.overrides)).fusion == agent.fusion


def test_role_argv_round_trips_every_field_a_command_exposes(tmp_path):
    """Configs with every exposed field off its default survive argv -> parse -> config."""
    from dataclasses import fields

    from services import cli
    from services.actor.config import ActorConfig
    from services.commands import actor, learner, replay
    from services.learner.config import LearnerConfig
    from services.replay.config import MiB, ReplayConfig

    parser = _vtt_parser()
    rep = ReplayConfig(run="r1", replay_id="rep-2", capacity_steps=777, action_dim=4, seq_len=5,
                       data_dir=str(tmp_path / "data"), segment_bytes=3 * MiB,
                       max_disk_bytes=40 * MiB, fsync=False, min_size=33,
                       samples_per_insert=1.25, error_buffer=99.5, sample_threads=3, seed=9,
                       demos=str(tmp_path / "demos"), demo_ratio=0.25)
    back = replay.config(cli.parse(parser, replay.argv(rep, [])))
    assert back == rep
    changed = {f.name for f in fields(ReplayConfig)
               if getattr(rep, f.name) != getattr(ReplayConfig(action_dim=4), f.name)}
    assert changed >= {"run", "replay_id", "capacity_steps", "seq_len", "data_dir", "fsync",
                       "segment_bytes", "max_disk_bytes", "min_size", "samples_per_insert",
                       "error_buffer", "sample_threads", "seed", "demos", "demo_ratio"}

    lrn = LearnerConfig(run="r1", task="door", run_dir=str(tmp_path / "l"), replay_id="rep-2",
                        min_env_steps=11, pretrain_updates=12, env_steps=13, max_updates=14,
                        publish_every=15, checkpoint_every=16, eval_every_steps=17,
                        eval_episodes=18, eval_seed=eval_seed(3), eval_workers=1,
                        prefetch_depth=4, replay_silence_s=7.5, tensorboard=False,
                        video_episodes=5,
                        env_overrides={"max_episode_steps": 60, "curriculum": False})
    args = cli.parse(parser, learner.argv(lrn, [], 3, ["tcp/127.0.0.1:7"]))
    assert learner.config(args, lrn.run_dir, False) == lrn

    act = ActorConfig(run="r1", actor_id="x-1", task="peg_insertion", num_envs=3, seed=4,
                      seed_stream=8, chunk_steps=5, outbox_capacity=6, resend_after_s=1.5,
                      ack_silence_s=2.5, random_steps=70, explore=False, env_workers=False,
                      env_overrides={"max_episode_steps": 90, "camera_eye": (1.0, 0.1, 0.5)})
    assert actor.config(cli.parse(parser, actor.argv(act, [], []))) == act


def test_learner_argv_refuses_an_eval_seed_its_command_cannot_derive(tmp_path):
    import pytest

    from services.commands import learner
    from services.learner.config import LearnerConfig

    with pytest.raises(ValueError, match="derives it from --seed"):
        learner.argv(LearnerConfig(run_dir=str(tmp_path), eval_seed=123), [], 0, [])


def test_vtt_up_with_no_flags_is_upconfig_with_no_arguments_the_learning_recipe():
    """`vtt up` and `UpConfig()` from Python are one run: the learning recipe's pacing, and the
    recipe's task overrides in the agent every role builds."""
    from services.commands import up as up_command
    from services.run_spec import LEARN_RECIPE, LEARN_TASK_OVERRIDES, UpConfig

    args = _vtt_parser().parse_args(["up"])
    assert up_command.config(args) == UpConfig()
    cfg = UpConfig()
    assert (cfg.min_env_steps, cfg.pretrain_updates, cfg.updates_per_step, cfg.eval_every_steps,
            cfg.eval_episodes) == tuple(LEARN_RECIPE[k] for k in (
                "min_steps", "pretrain", "updates_per_step", "eval_every", "eval_episodes"))
    assert cfg.agent_sets == LEARN_TASK_OVERRIDES["reach"]
    mine = UpConfig(overrides=["sac.lr=3e-4"])
    assert mine.agent_sets[-1] == "sac.lr=3e-4"  # the user's value comes last, and wins
    assert UpConfig(task="pushing").agent_sets == []


def test_replay_pacing_is_one_rule_for_local_mode_and_vtt_up(tmp_path):
    from services.launch.up import Up, UpConfig
    from services.run_spec import LocalConfig, eval_seed

    cfg = agent_config("tiny", "vtt", "reach")
    # an iteration samples 8 + 8 + 8 windows at the tiny preset: 12 per step at 0.5; the
    # tolerance lets an insert of 32 steps (384 windows) and the biggest batch (8) through
    assert replay_pacing(cfg, 0.5, 1000, 32) == {"min_size": 1000, "samples_per_insert": 12.0,
                                                 "error_buffer": 12.0 * 32 + 2 * 8}
    # no window exists before seq_len + 1 frames; no ratio, no tolerance
    assert replay_pacing(cfg, 0.0, 2, 32) == {"min_size": cfg.seq_len + 1,
                                              "samples_per_insert": 0.0, "error_buffer": None}
    up = Up(UpConfig(preset="tiny", run_dir=str(tmp_path / "up"), min_env_steps=3, actors=2,
                     num_envs=2, updates_per_step=0.5))
    (replay,) = [c for c in up.children if c.role == "replay"]
    argv = replay.argv
    flags = {k: float(argv[argv.index(k) + 1])
             for k in ("--min-size", "--samples-per-insert", "--error-buffer")}
    # vtt up's agent takes the learning recipe's task overrides, as vtt local's does
    assert up.agent_cfg.latent.batch_size == 16 and up.agent_cfg.alignment_loss is False
    expected = replay_pacing(up.agent_cfg, 0.5, 3, 16 * 2 * 2)
    assert flags == {"--min-size": expected["min_size"],
                     "--samples-per-insert": expected["samples_per_insert"],
                     "--error-buffer": expected["error_buffer"]}
    assert LocalConfig(seed=3).eval_seed == eval_seed(3) == 10_003
    with pytest.raises(ValueError, match="updates_per_step must be >= 0"):
        replay_pacing(cfg, -0.5, 1000, 32)
