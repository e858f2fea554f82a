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


def test_encoder_lr_is_the_first_model_group_and_holds_on_resume(make_cfg, make_batch):
    """`latent.encoder_lr` sets the encoder's group of the model optimiser (None: `lr`); a
    one-group state (checkpoints from before the knob) loads into the two groups with the same
    per-parameter moments, and the configured lrs hold over the saved ones."""
    cfg = make_cfg(latent={"lr": 1e-3, "encoder_lr": 1e-4})
    agent = SlacAgent(cfg)
    enc, lat = agent.optim_model.param_groups
    assert (enc["lr"], lat["lr"]) == (1e-4, 1e-3)
    assert {id(p) for p in enc["params"]} == {id(p) for p in agent.encoder.parameters()}
    same = SlacAgent(make_cfg(latent={"lr": 1e-3, "encoder_lr": None}))
    assert [g["lr"] for g in same.optim_model.param_groups] == [1e-3, 1e-3]

    s, a = cfg.seq_len, cfg.action_dim
    same.update_model(make_batch(4, s, a, 0))
    state = same.state_dict()
    opt = state["optim_model"]
    ids = [i for g in opt["param_groups"] for i in g["params"]]
    one_group = {"state": opt["state"], "param_groups": [{**opt["param_groups"][0],
                                                          "params": ids, "lr": 5e-2}]}
    agent.load_state_dict({**state, "optim_model": one_group})
    assert [g["lr"] for g in agent.optim_model.param_groups] == [1e-4, 1e-3]
    first_enc = next(agent.encoder.parameters())
    first_lat = next(agent.latent.parameters())
    for p, q in ((first_enc, next(same.encoder.parameters())),
                 (first_lat, next(same.latent.parameters()))):
        assert torch.equal(agent.optim_model.state[p]["exp_avg"],
                           same.optim_model.state[q]["exp_avg"])


def test_a_smaller_encoder_lr_moves_the_encoder_less(make_cfg, make_batch):
    cfg = make_cfg(latent={"lr": 1e-3, "encoder_lr": 1e-5})
    slow, fast = SlacAgent(cfg), SlacAgent(make_cfg(latent={"lr": 1e-3, "encoder_lr": None}))
    batch = make_batch(4, cfg.seq_len, cfg.action_dim, 3)

    def moved(agent):
        before = [p.detach().clone() for p in agent.encoder.parameters()]
        lat = [p.detach().clone() for p in agent.latent.parameters()]
        agent.update_model(batch)
        enc = max((p - b).abs().max().item()
                  for p, b in zip(agent.encoder.parameters(), before, strict=True))
        lat_moved = max((p - b).abs().max().item()
                        for p, b in zip(agent.latent.parameters(), lat, strict=True))
        return enc, lat_moved

    (enc_slow, lat_slow), (enc_fast, lat_fast) = moved(slow), moved(fast)
    # Adam's first step moves every parameter with a gradient by about its lr
    assert enc_slow == pytest.approx(1e-5, rel=0.05) and enc_fast == pytest.approx(1e-3, rel=0.05)
    assert lat_slow == pytest.approx(lat_fast, rel=1e-6)
