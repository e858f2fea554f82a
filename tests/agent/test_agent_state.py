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


def test_one_model_lr_for_encoder_and_latent_model_and_it_holds_on_resume(make_cfg, make_batch):
    """The model step trains the encoder and the latent model at `latent.lr` (one group);
    the configured lr holds over the one a checkpoint was saved with, and a state of another
    group layout is refused with a clear error."""
    agent = SlacAgent(make_cfg(latent={"lr": 1e-3}))
    (group,) = agent.optim_model.param_groups
    params = {id(p) for p in group["params"]}
    assert params == {id(p) for p in [*agent.encoder.parameters(), *agent.latent.parameters()]}
    batch = make_batch(4, agent.cfg.seq_len, agent.cfg.action_dim, 3)
    before = [p.detach().clone() for p in agent.encoder.parameters()]
    agent.update_model(batch)
    moved = max((p - b).abs().max().item()
                for p, b in zip(agent.encoder.parameters(), before, strict=True))
    assert moved == pytest.approx(1e-3, rel=0.05)  # Adam's first step: about the lr

    state = agent.state_dict()
    resumed = SlacAgent(make_cfg(latent={"lr": 2e-4}))
    resumed.load_state_dict(state)
    assert [g["lr"] for g in resumed.optim_model.param_groups] == [2e-4]
    opt = state["optim_model"]
    ids = opt["param_groups"][0]["params"]
    two_groups = {**opt, "param_groups": [{**opt["param_groups"][0], "params": ids[:5]},
                                          {**opt["param_groups"][0], "params": ids[5:]}]}
    with pytest.raises(ValueError, match="optim_model does not fit"):
        resumed.load_state_dict({**state, "optim_model": two_groups})
