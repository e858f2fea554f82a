"""`sac.on_model_batch`: the SAC step trains on the model step's windows with the features that
step encoded (before its own update), so an iteration encodes its frames once; without the
option, or without a model step before it, a SAC step without a batch is refused."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from services.builder import error_buffer, windows_per_iteration
from vtt.agent import SlacAgent


def _encoder_calls(agent: SlacAgent) -> list[int]:
    """Frames of every encoder call the agent makes from now on."""
    frames: list[int] = []
    encode = agent.encoder.forward_with_aux

    def counted(rgb, wrench):
        frames.append(rgb.shape[0])
        return encode(rgb, wrench)

    agent.encoder.forward_with_aux = counted
    return frames


def test_an_iteration_encodes_its_frames_once(make_cfg, make_batch):
    cfg = make_cfg(sac={"on_model_batch": True}, alignment_loss=False)
    agent = SlacAgent(cfg)
    frames = _encoder_calls(agent)
    critic_before = [p.detach().clone() for p in agent.critic.parameters()]
    out = agent.iteration(make_batch(4, cfg.seq_len, cfg.action_dim), None)
    assert frames == [4 * (cfg.seq_len + 1)]  # the model step's frames, none for the SAC step
    assert agent.steps == {"model": 1, "sac": 1, "alignment": 0}
    assert all(np.isfinite(v) for v in out.values()) and "sac/critic" in out
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, agent.critic.parameters(),
                                                     strict=True))
    # the same iteration with a SAC batch of its own encodes twice
    plain = SlacAgent(make_cfg(alignment_loss=False))
    frames = _encoder_calls(plain)
    plain.iteration(make_batch(4, cfg.seq_len, cfg.action_dim),
                    make_batch(8, cfg.seq_len, cfg.action_dim, seed=1))
    assert frames[0] == 4 * (cfg.seq_len + 1) and sum(frames[1:]) == 8 * (cfg.seq_len + 1)


def test_the_sac_step_sees_the_model_windows_features_before_the_update(make_cfg, make_batch):
    cfg = make_cfg(sac={"on_model_batch": True})
    agent = SlacAgent(cfg)
    before = copy.deepcopy(agent)
    batch = make_batch(4, cfg.seq_len, cfg.action_dim, seed=3)
    agent.update_model(batch)
    features, windows = agent._model_windows
    with torch.no_grad():
        expected = before.encode(*(before.to_device(batch)[k] for k in ("rgb", "wrench")))
    torch.testing.assert_close(features, expected.feature, rtol=1e-4, atol=1e-5)
    assert torch.equal(windows["action"], torch.from_numpy(batch["action"]))
    assert not features.requires_grad
    agent.update_sac(None)
    assert agent._model_windows is None  # one SAC step per model step


def test_a_sac_step_without_a_batch_needs_the_option_and_a_model_step(make_cfg, make_batch):
    cfg = make_cfg(sac={"on_model_batch": True})
    with pytest.raises(ValueError, match="needs sac.on_model_batch and a model step"):
        SlacAgent(cfg).update_sac(None)
    plain = SlacAgent(make_cfg())
    plain.update_model(make_batch(4, cfg.seq_len, cfg.action_dim))
    with pytest.raises(ValueError, match="needs sac.on_model_batch"):
        plain.update_sac(None)
    with pytest.raises(ValueError, match="cannot train the encoder through the critic"):
        SlacAgent(make_cfg(sac={"on_model_batch": True, "critic_grad_to_encoder": True}))


def test_the_replay_paces_model_windows_only(make_cfg):
    plain, reused = make_cfg(alignment_loss=False), make_cfg(sac={"on_model_batch": True},
                                                           alignment_loss=False)
    assert windows_per_iteration(plain) == plain.latent.batch_size + plain.sac.batch_size
    assert windows_per_iteration(reused) == reused.latent.batch_size
    assert error_buffer(reused, 1.0, 16) == 16 + 2 * reused.latent.batch_size
