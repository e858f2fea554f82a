"""`vtt export policy`: the exported program, run by a Python that cannot import this
repository, acts as `vtt.policy.Policy` does on the same episode."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from services.builder import agent_config
from services.cli import main
from vtt.learning.learner import ScheduleConfig, SlacLearner
from vtt.policy import Policy

# what a robot computer runs: torch and the two exported files, nothing of this repository
STANDALONE = """
import importlib.abc, json, sys

class NoRepo(importlib.abc.MetaPathFinder):  # this repository's packages cannot load here
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("vtt", "services", "proto", "bench"):
            raise ImportError(f"{name} is this repository's")

sys.meta_path.insert(0, NoRepo())
import numpy as np, torch
contract = json.load(open("policy.json"))
policy = torch.export.load(contract["program"]).module()
data = np.load(sys.argv[1])
with torch.no_grad():
    out = policy(torch.from_numpy(data["rgb"]), torch.from_numpy(data["wrench"]),
                 torch.from_numpy(data["actions"]))
np.save(sys.argv[2], out.numpy())
assert not [m for m in sys.modules if m.partition(".")[0] in ("vtt", "services", "proto")]
"""


def _histories(rgbs, wrenches, actions, s):
    """The contract's padding, written out from an episode: at step t the frames
    max(0, t-S+1)..t with frame 0 repeated before the start, and the actions between them
    (zero before the start)."""
    rgb_h, wrench_h, action_h = [], [], []
    for t in range(len(rgbs)):
        idx = [max(0, i) for i in range(t - s + 1, t + 1)]
        rgb_h.append(rgbs[idx])
        wrench_h.append(wrenches[idx])
        acts = [actions[i] if i >= 0 else np.zeros_like(actions[0])
                for i in range(t - s + 1, t)]
        action_h.append(np.stack(acts))
    return np.stack(rgb_h), np.stack(wrench_h), np.stack(action_h).astype(np.float32)


def test_the_exported_policy_acts_as_the_in_repo_policy_without_the_repo(tmp_path):
    cfg = agent_config("tiny", "vtt", "reach")
    learner = SlacLearner(ScheduleConfig(run_dir=str(tmp_path / "run"), tensorboard=False), cfg)
    learner.checkpoint()
    weights = learner.agent.actor_weights()
    out = tmp_path / "exported"
    assert main(["export", "policy", str(tmp_path / "run"), str(out), "--json"]) == 0
    contract = json.loads((out / "policy.json").read_text())
    s, a = contract["seq_len"], contract["action_dim"]
    assert (s, a) == (cfg.seq_len, cfg.action_dim) and contract["task"] == "reach"
    assert contract["inputs"]["rgb"]["shape"] == ["B", s, 3, 84, 84]

    rng = np.random.default_rng(0)
    steps = s + 3  # past the padded start
    rgbs = rng.integers(0, 256, (steps, 3, 84, 84), dtype=np.uint8)
    wrenches = rng.normal(size=(steps, 6)).astype(np.float32)
    policy = Policy(cfg, num_envs=1, bf16=False)
    policy.load_weights(weights)
    policy.reset()
    acted = np.stack([policy.act({"rgb": rgbs[t:t + 1], "wrench": wrenches[t:t + 1]},
                                 explore=False)[0] for t in range(steps)])

    rgb_h, wrench_h, action_h = _histories(rgbs, wrenches, acted, s)
    np.savez(tmp_path / "in.npz", rgb=rgb_h, wrench=wrench_h, actions=action_h)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OMP_NUM_THREADS": "1"}
    subprocess.run([sys.executable, "-I", "-c", STANDALONE, str(tmp_path / "in.npz"),
                    str(tmp_path / "out.npy")], cwd=out, env=env, check=True, timeout=120)
    exported = np.load(tmp_path / "out.npy")
    assert exported.shape == (steps, a)  # every step's history in one batch
    np.testing.assert_allclose(exported, acted, atol=1e-5, rtol=0)


def test_export_refuses_a_missing_checkpoint_in_one_line(tmp_path, capsys):
    assert main(["export", "policy", str(tmp_path / "none"), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no checkpoint file or run folder" in err[0]
    assert not (tmp_path / "out").exists()
