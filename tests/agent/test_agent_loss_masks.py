"""Which steps reach the model's losses: the terminal step's reward does, padding does not."""

from __future__ import annotations

import numpy as np
import torch

from tests.agent.conftest import tiny_config
from vtt.agent import SlacAgent, random_batch, real_steps
from vtt.models.latent import LatentModel
from vtt.replay.sampler import WindowSampler
from vtt.replay.store import SequenceStore


def _reward_loss(batch) -> float:
    agent = SlacAgent(tiny_config())  # same seed: the same networks and noise every time
    return agent.update_model(batch)["reward"]


def test_the_terminal_steps_reward_is_fitted():
    batch = random_batch(4, 3, 3, seed=0, done_rate=0.0)
    batch["done"][:, -1] = 1.0  # every window ends on a terminal step (a success)
    batch["reward"][:, -1] = 0.0
    without_bonus = _reward_loss(batch)
    batch["reward"][:, -1] = 25.0
    with_bonus = _reward_loss(batch)
    # The +25 is far from the fresh reward model's prediction: the NLL must grow by a lot.
    assert with_bonus > without_bonus + 100.0


def _padded_store_batch(seq_len: int = 3):
    """Windows of a 2-step episode from a real store: every window is padded."""
    rng = np.random.default_rng(0)
    store = SequenceStore(capacity_steps=64, action_dim=3, seq_len=seq_len)
    frames = rng.integers(0, 256, (3, 3, 84, 84), dtype=np.uint8)
    store.begin_episode("e", frames[0], np.zeros(6, np.float32), False)
    store.append("e", frames[1:], np.zeros((2, 6), np.float32), np.zeros(2),
                 rng.uniform(-1, 1, (2, 3)).astype(np.float32), np.array([-1.0, -2.0], np.float32),
                 np.array([False, True]), np.zeros(2, bool))
    return WindowSampler(store, seed=0).sample(16)


def test_real_steps_finds_exactly_the_stores_padding():
    batch = _padded_store_batch()
    mask = real_steps({k: torch.from_numpy(v) for k, v in batch.items()}).numpy()
    # A window ending at frame 1 has two padded steps, one ending at frame 2 has one.
    last_reward = batch["reward"][:, -1]
    expected = np.where(last_reward[:, None] == -1.0, [[0, 0, 1]], [[0, 1, 1]])
    np.testing.assert_array_equal(mask, expected)
    assert {-1.0, -2.0} == set(last_reward.tolist())  # both kinds of window were drawn


def test_padded_steps_add_nothing_to_the_losses():
    torch.manual_seed(0)
    model = LatentModel(16, 3, z1_dim=8, z2_dim=16, hidden=32, decoder_channels=16)
    feats, actions = torch.randn(2, 4, 16), torch.rand(2, 3, 3) * 2 - 1
    images, rewards = torch.rand(2, 4, 3, 84, 84), torch.randn(2, 3)
    mask = torch.tensor([[0.0, 1.0, 1.0], [1.0, 1.0, 1.0]])  # window 0: step 0 is padding

    def losses(images, rewards):
        gen = torch.Generator().manual_seed(1)
        return model.calculate_loss(feats, images, actions, rewards, mask, generator=gen)

    base = losses(images, rewards)
    other_images, other_rewards = images.clone(), rewards.clone()
    other_images[0, 1] = torch.rand(3, 84, 84)  # the frame after the padded step
    other_rewards[0, 0] = 25.0  # the padded step's reward
    moved = losses(other_images, other_rewards)
    assert torch.equal(base["image"], moved["image"])
    assert torch.equal(base["reward"], moved["reward"])
    # ...and the same changes on a real step do count.
    other_rewards[1, 0] = 25.0
    assert not torch.equal(base["reward"], losses(images, other_rewards)["reward"])
