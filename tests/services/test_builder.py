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


def test_bf16_is_on_where_the_cpu_has_bf16_units_unless_set():
    from vtt.hardware import cpu_bf16_units

    assert agent_config("tiny", "vtt", "reach").bf16 is cpu_bf16_units()
    for value, want in (("false", False), ("true", True), ("off", False), ("on", True),
                        ("auto", cpu_bf16_units())):
        over = parse_overrides([f"bf16={value}"])
        assert agent_config("tiny", "vtt", "reach", bf16=True, overrides=over).bf16 is want
    assert agent_config("tiny", "vtt", "reach", bf16=False).bf16 is False
    import torch

    if not torch.cuda.is_available():  # the device is resolved as the agent resolves it
        with pytest.raises(UserError, match="--device: device 'cuda' asked for, but CUDA"):
            agent_config("tiny", "vtt", "reach", device="cuda")
    with pytest.raises(UserError, match="bf16 must be one of auto, on, off, got 'yes'"):
        agent_config("tiny", "vtt", "reach", overrides=parse_overrides(["bf16=yes"]))
