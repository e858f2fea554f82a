"""The actor's encoder + policy head as a self-contained `torch.export` program, for a robot
computer that has torch and not this repository.

    out = export_policy("runs/x/checkpoints/best.pt", "exported/")
    # exported/policy.pt2: torch.export.load(...).module()(rgb, wrench, actions) -> action
    # exported/policy.json: the observation contract (CONTRACT_KEYS, below)

The program takes one history per row, as SLAC's actor sees it (`vtt.policy.Policy` keeps the
same one incrementally): `rgb` uint8 (B, S, 3, 84, 84), the last S frames, oldest first;
`wrench` float32 (B, S, 6), the wrist wrenches of those frames; `actions` float32
(B, S-1, A), the actions taken between them. It returns float32 (B, A) in [-1, 1]: the tanh
of the policy's mean (deterministic, `Policy.act(..., explore=False)`). At an episode's start
the history is padded as SLAC pads it: the first observation repeated S times and zero
actions; then each step shifts the oldest frame and action out. B is dynamic; the program is
fp32 (a bf16-trained agent is exported in fp32, the precision `Policy` acts in without bf16).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from torch import Tensor, nn

from vtt import models
from vtt.models.sac import TanhGaussianActor, actor_input
from vtt.spec import IMAGE_SHAPE, WRENCH_DIM

PROGRAM = "policy.pt2"
CONTRACT = "policy.json"
FORMAT = "vtt-policy/1"
PADDING = ("at an episode's start the first observation fills all S frames and the S-1 "
           "actions are zero; each later step drops the oldest frame and action and appends "
           "the newest observation and the action executed before it")


class HistoryPolicy(nn.Module):
    """forward(rgb (B,S,3,84,84) uint8, wrench (B,S,6), actions (B,S-1,A)) -> (B,A) action."""

    def __init__(self, encoder: nn.Module, actor: nn.Module):
        super().__init__()
        self.encoder = encoder
        self.actor = actor

    def forward(self, rgb: Tensor, wrench: Tensor, actions: Tensor) -> Tensor:
        feature = self.encoder(rgb, wrench).feature  # (B, S, F) fp32
        return self.actor(actor_input(feature, actions))


def history_policy(agent_cfg, weights: dict[str, Tensor]) -> HistoryPolicy:
    """The encoder and actor of `agent_cfg` with `weights` ('encoder.*', 'actor.*'), in eval
    mode, fp32 on the CPU."""
    encoder = models.make_encoder(agent_cfg.fusion).eval()
    s, a = agent_cfg.seq_len, agent_cfg.action_dim
    actor = TanhGaussianActor(s * encoder.feature_dim + (s - 1) * a, a, agent_cfg.sac.hidden)
    for prefix, net in (("encoder", encoder), ("actor", actor)):
        part = {k.partition(".")[2]: v for k, v in weights.items() if k.startswith(prefix + ".")}
        net.load_state_dict(part, strict=True)
    net = HistoryPolicy(encoder, actor.eval()).eval()
    net.requires_grad_(False)
    return net


def example_inputs(agent_cfg, batch: int = 2) -> tuple[Tensor, Tensor, Tensor]:
    s, a = agent_cfg.seq_len, agent_cfg.action_dim
    gen = torch.Generator().manual_seed(0)
    rgb = torch.randint(0, 256, (batch, s, *IMAGE_SHAPE), dtype=torch.uint8, generator=gen)
    wrench = torch.randn(batch, s, WRENCH_DIM, generator=gen)
    actions = torch.rand(batch, s - 1, a, generator=gen) * 2 - 1
    return rgb, wrench, actions


def export_policy(checkpoint, out_dir, which: str | None = None) -> dict:
    """Export a checkpoint's (a file, or a run folder: best.pt when present) actor into
    `out_dir`: the program and its contract; returns the contract."""
    from vtt.config import to_dict
    from vtt.learning.guard_runs import load_actor

    agent_cfg, weights, meta = load_actor(checkpoint, which)
    net = history_policy(agent_cfg, weights)
    batch = torch.export.Dim("batch", min=1, max=1024)
    dynamic = {"rgb": {0: batch}, "wrench": {0: batch}, "actions": {0: batch}}
    with torch.no_grad():
        program = torch.export.export(net, example_inputs(agent_cfg), dynamic_shapes=dynamic)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".tmp-{PROGRAM}"
    torch.export.save(program, str(tmp))
    tmp.replace(out / PROGRAM)
    s, a = agent_cfg.seq_len, agent_cfg.action_dim
    contract = {
        "format": FORMAT,
        "program": PROGRAM,
        "sha256": hashlib.sha256((out / PROGRAM).read_bytes()).hexdigest(),
        "load": f"torch.export.load('{PROGRAM}').module()(rgb, wrench, actions)",
        "torch": torch.__version__,
        "inputs": {
            "rgb": {"dtype": "uint8", "shape": ["B", s, *IMAGE_SHAPE],
                    "meaning": "the last S camera frames, oldest first, RGB channels first"},
            "wrench": {"dtype": "float32", "shape": ["B", s, WRENCH_DIM],
                       "meaning": "the wrist wrench of each frame: force xyz (N), torque xyz "
                                  "(Nm), the static hand weight removed"},
            "actions": {"dtype": "float32", "shape": ["B", s - 1, a],
                        "meaning": "the actions executed between the frames, oldest first"},
        },
        "output": {"dtype": "float32", "shape": ["B", a], "range": [-1.0, 1.0],
                   "meaning": "tanh of the policy's mean action (deterministic)"},
        "padding": PADDING,
        "seq_len": s, "action_dim": a, "batch": {"min": 1, "max": 1024},
        "task": meta["task"], "fusion": agent_cfg.fusion.name,
        "env_overrides": meta["env_overrides"],
        "checkpoint": meta["checkpoint"],
        "learner_step": meta["learner_step"],
        "env_steps": meta["env_steps"],
        "best_eval": meta["best_eval"],
        "agent": to_dict(agent_cfg),
    }
    (out / CONTRACT).write_text(json.dumps(contract, indent=2) + "\n")
    return contract
