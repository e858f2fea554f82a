"""The builder: the agent config (presets, `--set` overrides and their types)."""

from __future__ import annotations

import pytest

from services.builder import agent_config, parse_overrides
from services.errors import UserError


def test_agent_config_and_overrides():
    cfg = agent_config("cpu", "concat", "door", overrides={"sac": {"batch_size": 16}})
    assert cfg.action_dim == 5 and cfg.fusion.name == "concat" and cfg.sac.batch_size == 16
    assert parse_overrides(["a.b=1", "a.c=x", "d=true"]) == {"a": {"b": 1, "c": "x"}, "d": True}
    with pytest.raises(UserError, match="unknown task 'juggling'"):
        agent_config("cpu", "vtt", "juggling")
    with pytest.raises(UserError, match="must look like section.field=value"):
        parse_overrides(["novalue"])
    with pytest.raises(UserError, match="sac.batch_size takes int, got 'x'"):
        agent_config("cpu", "vtt", "reach", overrides=parse_overrides(["sac.batch_size=x"]))
    lr_as_int = agent_config("cpu", "vtt", "reach", overrides=parse_overrides(["sac.lr=1"]))
    assert lr_as_int.sac.lr == 1.0 and isinstance(lr_as_int.sac.lr, float)
