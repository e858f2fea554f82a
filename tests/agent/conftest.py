"""Fixtures for the agent tests: a tiny config and random batches of the shared contract."""

from __future__ import annotations

import pytest
import torch

from vtt.agent import random_batch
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
