"""Determinism and checkpoints: same seed, same agent; a state_dict round trip resumes exactly."""

from __future__ import annotations

import io

import pytest
import torch

from vtt.agent import SlacAgent


def params_equal(a: SlacAgent, b: SlacAgent) -> bool:
    for name, net in a.networks.items():
        other = b.networks[name].state_dict()
        if not all(torch.equal(v, other[k]) for k, v in net.state_dict().items()):
            return False
    return True


def batches(make_batch, cfg, seed):
    s, a = cfg.seq_len, cfg.action_dim
    return (make_batch(4, s, a, seed), make_batch(8, s, a, seed + 1), make_batch(4, s, a, seed + 2))


def test_same_seed_same_parameters_and_first_update(make_cfg, make_batch):
    cfg = make_cfg()
    a, b = SlacAgent(cfg), SlacAgent(cfg)
    assert params_equal(a, b)
    out_a = a.iteration(*batches(make_batch, cfg, 0))
    out_b = b.iteration(*batches(make_batch, cfg, 0))
    assert {k: v for k, v in out_a.items() if not k.startswith("time/")} == {
        k: v for k, v in out_b.items() if not k.startswith("time/")
    }
    assert params_equal(a, b)
    c = SlacAgent(make_cfg(seed=1))
    assert not params_equal(a, c)


def test_state_dict_round_trip_resumes_identically(make_cfg, make_batch):
    cfg = make_cfg()
    a = SlacAgent(cfg)
    for i in range(2):
        a.iteration(*batches(make_batch, cfg, 10 * i))
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    b = SlacAgent(make_cfg(seed=123))
    b.load_state_dict(state)
    assert b.steps == a.steps == {"model": 2, "sac": 2, "alignment": 2}
    assert params_equal(a, b)
    out_a = a.iteration(*batches(make_batch, cfg, 50))
    out_b = b.iteration(*batches(make_batch, cfg, 50))
    strip = lambda d: {k: v for k, v in d.items() if not k.startswith("time/")}  # noqa: E731
    assert strip(out_a) == strip(out_b)
    assert params_equal(a, b)
    assert torch.equal(a.log_alpha, b.log_alpha)


def test_load_state_dict_names_what_is_missing(make_cfg):
    agent = SlacAgent(make_cfg())
    state = agent.state_dict()
    del state["critic_target"]
    with pytest.raises(ValueError, match="critic_target"):
        agent.load_state_dict(state)


def test_bad_batches_and_devices_are_refused(make_cfg, make_batch):
    cfg = make_cfg()
    agent = SlacAgent(cfg)
    good = make_batch(4, cfg.seq_len, cfg.action_dim)
    with pytest.raises(ValueError, match="lacks"):
        agent.update_model({k: v for k, v in good.items() if k != "reward"})
    with pytest.raises(ValueError, match="action"):
        agent.update_sac({**good, "action": good["action"][..., :2]})
    with pytest.raises(ValueError, match="rgb"):
        agent.update_model({**good, "rgb": good["rgb"][:, :2]})
    with pytest.raises(ValueError, match="wrench"):
        agent.update_model({**good, "wrench": good["wrench"].astype("float64")})
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA"):
            SlacAgent(make_cfg(device="cuda"))
    with pytest.raises(ValueError, match="device"):
        SlacAgent(make_cfg(device="tpu9"))
