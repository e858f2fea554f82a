"""Weights export and import: safetensors round trip, digest, numpy conversion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vtt import weights as W
from vtt.agent import SlacAgent
from vtt.policy import Policy


def test_safetensors_round_trip_is_bit_exact(tmp_path, make_cfg, make_batch):
    cfg = make_cfg()
    agent = SlacAgent(cfg)
    agent.update_model(make_batch(4, cfg.seq_len, cfg.action_dim))
    tensors = agent.actor_weights()
    assert all(k.startswith(("encoder.", "actor.")) for k in tensors)
    path = tmp_path / "w.safetensors"
    W.save(path, tensors, metadata={"version": "3"})
    loaded = W.load(path)
    assert loaded.keys() == tensors.keys()
    for k, v in tensors.items():
        assert loaded[k].dtype == v.dtype and torch.equal(loaded[k], v), k
    assert W.digest(loaded) == W.digest(tensors)
    assert W.load_metadata(path) == {"version": "3"}
    assert not (tmp_path / "w.safetensors.tmp").exists()


def test_digest_matches_numpy_and_sees_every_change(make_cfg):
    tensors = SlacAgent(make_cfg()).actor_weights()
    arrays = W.to_numpy(tensors)
    d = W.digest(tensors)
    assert W.digest(arrays) == d
    back = W.from_numpy(arrays)
    assert all(torch.equal(back[k], tensors[k]) for k in tensors)
    name = next(iter(tensors))
    changed = dict(tensors)
    changed[name] = tensors[name].clone()
    changed[name].view(-1)[0] += 1.0
    assert W.digest(changed) != d
    renamed = {("x" + k if k == name else k): v for k, v in tensors.items()}
    assert W.digest(renamed) != d
    reshaped = dict(tensors)
    reshaped[name] = tensors[name].reshape(-1)
    assert W.digest(reshaped) != d if tensors[name].dim() > 1 else True
    as_double = dict(tensors)
    as_double[name] = tensors[name].double()
    assert W.digest(as_double) != d


def test_read_only_wire_arrays_load_into_a_policy(make_cfg):
    cfg = make_cfg()
    agent = SlacAgent(cfg)
    arrays = W.to_numpy(agent.actor_weights())
    wire = {}
    for k, a in arrays.items():  # as decoded with numpy.frombuffer: read-only
        ro = np.frombuffer(a.tobytes(), dtype=a.dtype).reshape(a.shape)
        assert not ro.flags.writeable
        wire[k] = ro
    p1, p2 = Policy(cfg, num_envs=1), Policy(cfg, num_envs=1)
    p1.load_weights(W.from_numpy(wire))
    p2.load_weights(wire)
    obs = {"rgb": np.full((1, 3, 84, 84), 100, np.uint8), "wrench": np.ones((1, 6), np.float32)}
    np.testing.assert_array_equal(p1.act(obs, explore=False), p2.act(obs, explore=False))
    assert W.digest({k: v for k, v in p1.encoder.state_dict().items()}) == W.digest(
        {k.removeprefix("encoder."): v for k, v in wire.items() if k.startswith("encoder.")}
    )


def test_bad_weights_are_refused():
    with pytest.raises(ValueError, match="bfloat16"):
        W.to_numpy({"a": torch.zeros(2, dtype=torch.bfloat16)})
    with pytest.raises(ValueError, match="not a tensor"):
        W.digest({"a": [1, 2]})
    with pytest.raises(ValueError, match="numpy"):
        W.from_numpy({"a": torch.zeros(2)})
