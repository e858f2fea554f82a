"""Which parameters each update step trains: gradients reach exactly the ones that should learn."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vtt.agent import SlacAgent


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def unchanged(module: torch.nn.Module, before: dict[str, torch.Tensor]) -> bool:
    return all(torch.equal(v, before[k]) for k, v in module.state_dict().items())


def no_grads(module: torch.nn.Module) -> bool:
    return all(p.grad is None for p in module.parameters())


def missing_grads(module: torch.nn.Module) -> list[str]:
    return [n for n, p in module.named_parameters() if p.grad is None or not p.grad.any()]


@pytest.mark.parametrize("fusion", ["vtt", "concat"])
def test_model_step_trains_encoder_and_latent_only(make_cfg, make_batch, fusion):
    cfg = make_cfg(fusion)
    agent = SlacAgent(cfg)
    batch = make_batch(4, cfg.seq_len, cfg.action_dim)
    actor, critic = snapshot(agent.actor), snapshot(agent.critic)
    encoder = snapshot(agent.encoder)
    losses = agent.update_model(batch)
    assert {"kld", "image", "reward", "align", "contact", "total"} <= set(losses)
    assert missing_grads(agent.latent) == []
    assert missing_grads(agent.encoder) == []
    assert not unchanged(agent.encoder, encoder)
    assert no_grads(agent.actor) and no_grads(agent.critic)
    assert unchanged(agent.actor, actor) and unchanged(agent.critic, critic)


def test_model_step_without_contact_loss_leaves_contact_head(make_cfg, make_batch):
    cfg = make_cfg("concat", contact_loss=False, alignment_loss=False)
    agent = SlacAgent(cfg)
    losses = agent.update_model(make_batch(4, cfg.seq_len, cfg.action_dim))
    assert "contact" not in losses and "align" not in losses
    assert agent.encoder.contact_head.weight.grad is None
    assert agent.encoder.align_head.weight.grad is None
    assert agent.update_alignment(make_batch(4, cfg.seq_len, cfg.action_dim)) == {}


def test_sac_step_without_critic_grad_leaves_encoder_and_latent(make_cfg, make_batch):
    cfg = make_cfg(sac={"critic_grad_to_encoder": False})
    agent = SlacAgent(cfg)
    encoder, latent = snapshot(agent.encoder), snapshot(agent.latent)
    target = snapshot(agent.critic_target)
    alpha = agent.log_alpha.item()
    losses = agent.update_sac(make_batch(8, cfg.seq_len, cfg.action_dim))
    assert {"critic", "actor", "alpha_loss", "entropy", "alpha"} <= set(losses)
    assert no_grads(agent.encoder) and no_grads(agent.latent)
    assert unchanged(agent.encoder, encoder) and unchanged(agent.latent, latent)
    assert missing_grads(agent.actor) == []
    assert missing_grads(agent.critic) == []
    assert agent.log_alpha.item() != alpha
    assert not unchanged(agent.critic_target, target)  # soft update moved it
    assert all(not p.requires_grad for p in agent.critic_target.parameters())


def test_sac_step_with_critic_grad_trains_encoder(make_cfg, make_batch):
    cfg = make_cfg(sac={"critic_grad_to_encoder": True})
    agent = SlacAgent(cfg)
    encoder, latent = snapshot(agent.encoder), snapshot(agent.latent)
    agent.update_sac(make_batch(8, cfg.seq_len, cfg.action_dim))
    assert not unchanged(agent.encoder, encoder)
    # The posterior carries the gradient but the critic optimiser does not step it.
    assert unchanged(agent.latent, latent) and no_grads(agent.latent)


def test_alignment_step_touches_encoder_only(make_cfg, make_batch):
    cfg = make_cfg()
    agent = SlacAgent(cfg)
    before = {name: snapshot(net) for name, net in agent.networks.items()}
    losses = agent.update_alignment(make_batch(4, cfg.seq_len, cfg.action_dim, seed=3))
    assert set(losses) == {"align"}
    assert not unchanged(agent.encoder, before["encoder"])
    for name in ("latent", "actor", "critic", "critic_target"):
        net = agent.networks[name]
        assert unchanged(net, before[name]), name
        assert no_grads(net), name


@pytest.mark.parametrize("fusion", ["vtt", "concat"])
def test_chunked_encoding_computes_the_same(make_cfg, make_batch, fusion):
    """encode_chunk splits the no-grad SAC encode and the alignment step: same results."""
    whole, chunked = SlacAgent(make_cfg(fusion, encode_chunk=0)), SlacAgent(
        make_cfg(fusion, encode_chunk=5)
    )
    cfg = whole.cfg
    batch = make_batch(4, cfg.seq_len, cfg.action_dim)
    rgb, wrench = torch.from_numpy(batch["rgb"]), torch.from_numpy(batch["wrench"])
    with torch.no_grad():
        a, b = whole.encode(rgb, wrench), chunked.encode(rgb, wrench)
    assert len(chunked._chunks(16)) == 4
    for x, y in zip(a, b, strict=True):
        assert x.shape == y.shape
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)
    la, lb = whole.update_alignment(batch)["align"], chunked.update_alignment(batch)["align"]
    assert abs(la - lb) < 1e-5
    for (name, p), q in zip(whole.encoder.named_parameters(), chunked.encoder.parameters(),
                            strict=True):
        # Adam's first step is ~lr * sign(grad): where a gradient is ~eps (1e-8) the summation
        # order can move an element by a few % of the lr (1e-3); a chunking bug moves many by ~lr
        torch.testing.assert_close(p, q, rtol=1e-5, atol=5e-5, msg=name)



def test_own_alignment_step_is_balanced_with_its_own_optimiser(make_cfg, make_batch):
    """alignment_step "own": the model step leaves the align token out; the alignment step
    takes half misaligned pairs (target 0) and half aligned frames (target 1), steps the
    encoder with its own Adam and leaves the model optimiser's state alone."""
    cfg = make_cfg(alignment_step="own")
    agent = SlacAgent(cfg)
    assert "optim_align" in agent.optimisers
    model_losses = agent.update_model(make_batch(4, cfg.seq_len, cfg.action_dim))
    assert "align" not in model_losses and "contact" in model_losses
    assert agent.encoder.readout.align_head.weight.grad is None  # the model step left it
    moments = {id(p): s["exp_avg"].clone() for p, s in agent.optim_model.state.items()}
    misaligned = make_batch(4, cfg.seq_len, cfg.action_dim, seed=3)
    aligned = make_batch(4, cfg.seq_len, cfg.action_dim, seed=4)
    before = {name: snapshot(net) for name, net in agent.networks.items()}
    # the step's loss is the balanced BCE: its value from the logits it was computed on
    rgb = np.concatenate([misaligned["rgb"][:2], aligned["rgb"][2:]])
    wrench = np.concatenate([misaligned["wrench"][:2], aligned["wrench"][2:]])
    with torch.no_grad():
        logit = agent.encode(torch.from_numpy(rgb), torch.from_numpy(wrench)).align_logit
    target = torch.zeros_like(logit)
    target[2:] = 1.0
    expected = torch.nn.functional.binary_cross_entropy_with_logits(logit, target).item()
    losses = agent.update_alignment(misaligned, aligned)
    assert abs(losses["align"] - expected) < 1e-5
    assert not unchanged(agent.encoder, before["encoder"])
    for name in ("latent", "actor", "critic", "critic_target"):
        assert unchanged(agent.networks[name], before[name]), name
    for p, s in agent.optim_model.state.items():  # the model's Adam did not step
        torch.testing.assert_close(s["exp_avg"], moments[id(p)])
    assert agent.optim_align.state  # its own did
    with pytest.raises(ValueError, match="needs the aligned"):
        agent.update_alignment(misaligned)


def test_alignment_step_names_are_checked(make_cfg):
    with pytest.raises(ValueError, match="alignment_step"):
        SlacAgent(make_cfg(alignment_step="separate"))


def test_alignment_auc_rises_from_chance_as_the_own_step_learns_a_separable_pairing(
        make_cfg, make_batch):
    """`alignment_auc` is the ROC AUC of the head's logits, aligned frames against misaligned
    ones: at chance for a fresh head, near 1 once the own step has learnt a pairing the wrench
    gives away; None without an alignment loss; it steps nothing."""
    from vtt.guard import roc_auc

    cfg = make_cfg(alignment_step="own")
    agent = SlacAgent(cfg)
    aligned = make_batch(8, cfg.seq_len, cfg.action_dim, seed=1)
    misaligned = make_batch(8, cfg.seq_len, cfg.action_dim, seed=2)
    aligned["wrench"][:] = 2.0  # the pairing: aligned frames feel +2, misaligned -2
    misaligned["wrench"][:] = -2.0
    before = snapshot(agent.encoder)
    first = agent.alignment_auc(aligned, misaligned)
    assert unchanged(agent.encoder, before) and agent.encoder.training  # eval only inside
    with torch.no_grad():
        logits = [agent.encode(torch.from_numpy(b["rgb"]), torch.from_numpy(b["wrench"]))
                  .align_logit.numpy() for b in (aligned, misaligned)]
    assert first == pytest.approx(roc_auc(*logits))
    for _ in range(30):
        agent.update_alignment(misaligned, aligned)
    assert agent.alignment_auc(aligned, misaligned) > 0.95
    # the same frames with their wrench swapped: the head now scores them the other way
    assert agent.alignment_auc(misaligned, aligned) < 0.05
    assert SlacAgent(make_cfg(alignment_loss=False)).alignment_auc(aligned, misaligned) is None
