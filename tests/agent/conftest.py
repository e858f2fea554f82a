"""Fixtures for the agent tests: a tiny config and random batches of the shared contract."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vtt.config import AgentConfig, preset


def tiny_config(fusion_name: str = "vtt", **overrides) -> AgentConfig:
    """The cpu preset shrunk further so that an update takes milliseconds."""
    base = {
        "fusion": {"name": fusion_name, "embed_dim": 32, "depth": 1, "num_heads": 2,
                   "compression": 4, "feature_dim": 16, "compress_hidden": 32,
                   "cnn_channels": 4},
        "latent": {"z1_dim": 8, "z2_dim": 16, "hidden": 32, "decoder_channels": 16},
        "sac": {"hidden": 32},
        "seq_len": 3,
        "action_dim": 3,
        "device": "cpu",
    }
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    return preset("cpu", **base)


def random_batch(batch_size: int, seq_len: int, action_dim: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    s1 = seq_len + 1
    return {
        "rgb": rng.integers(0, 256, (batch_size, s1, 3, 84, 84), dtype=np.uint8),
        "wrench": (rng.standard_normal((batch_size, s1, 6)) * 10).astype(np.float32),
        "contact": (rng.random((batch_size, s1)) < 0.5).astype(np.float32),
        "action": rng.uniform(-1, 1, (batch_size, seq_len, action_dim)).astype(np.float32),
        "reward": rng.standard_normal((batch_size, seq_len)).astype(np.float32),
        "done": (rng.random((batch_size, seq_len)) < 0.2).astype(np.float32),
    }


@pytest.fixture(autouse=True)
def _two_threads():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny models: one thread is fastest, also on a busy machine
    yield
    torch.set_num_threads(previous)


@pytest.fixture
def cfg() -> AgentConfig:
    return tiny_config()


@pytest.fixture
def batch(cfg) -> dict:
    return random_batch(4, cfg.seq_len, cfg.action_dim)


@pytest.fixture
def make_cfg():
    return tiny_config


@pytest.fixture
def make_batch():
    return random_batch
