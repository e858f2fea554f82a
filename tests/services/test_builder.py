"""The builder: the agent config (presets, `--set` overrides and their types) and the values
local mode and the separate processes derive from one rule."""

from __future__ import annotations

import pytest

from services.builder import (
    agent_config,
    error_buffer,
    eval_seed,
    parse_overrides,
    replay_pacing,
    samples_per_insert,
)
from services.errors import UserError


def test_agent_config_and_overrides():
    cfg = agent_config("cpu", "concat", "door", overrides={"sac": {"batch_size": 16}})
    assert cfg.action_dim == 5 and cfg.fusion.name == "concat" and cfg.sac.batch_size == 16
    assert parse_overrides(["a.b=1", "a.c=x", "d=true"]) == {"a": {"b": 1, "c": "x"}, "d": True}
    assert samples_per_insert(cfg, 0.5) == 0.5 * (32 + 16 + 32)
    with pytest.raises(UserError, match="unknown task 'juggling'"):
        agent_config("cpu", "vtt", "juggling")
    with pytest.raises(UserError, match="must look like section.field=value"):
        parse_overrides(["novalue"])
    with pytest.raises(UserError, match="sac.batch_size takes int, got 'x'"):
        agent_config("cpu", "vtt", "reach", overrides=parse_overrides(["sac.batch_size=x"]))
    lr_as_int = agent_config("cpu", "vtt", "reach", overrides=parse_overrides(["sac.lr=1"]))
    assert lr_as_int.sac.lr == 1.0 and isinstance(lr_as_int.sac.lr, float)


def test_replay_pacing_is_one_rule_for_local_mode_and_vtt_up(tmp_path):
    from services.launch.up import Up, UpConfig
    from services.run_spec import LocalConfig

    cfg = agent_config("tiny", "vtt", "reach")
    paced = replay_pacing(cfg, 0.5, 1000, 32)
    spi = samples_per_insert(cfg, 0.5)
    assert paced == {"min_size": 1000, "samples_per_insert": spi,
                     "error_buffer": error_buffer(cfg, spi, 32)}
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
