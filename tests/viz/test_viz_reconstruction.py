"""`vtt viz reconstruction` decodes a learner checkpoint's posterior on fresh task windows."""

import json

import numpy as np
import pytest
import torch

from services.cli import main
from services.commands.viz_reconstruction import rollout_windows
from tests.agent.conftest import tiny_config
from tests.conftest import user_error
from vtt.agent import SlacAgent
from vtt.config import to_dict
from vtt.learning.checkpoint import save_checkpoint


@pytest.fixture
def run_folder(tmp_path):
    cfg = tiny_config()
    agent = SlacAgent(cfg)
    run = tmp_path / "run"
    save_checkpoint(run / "checkpoints", {"agent": agent.state_dict(),
                                          "counters": {"learner_step": 3},
                                          "config": to_dict(cfg)})
    (run / "config.json").write_text(json.dumps({"local": {"task": "reach"}}))
    return run, agent, cfg


def test_summary_matches_the_reconstructions_and_the_png_is_written(run_folder, tmp_path, capsys):
    run, agent, cfg = run_folder
    out = tmp_path / "viz"
    code = main(["viz", "reconstruction", "--checkpoint", str(run), "--windows", "2",
                 "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["task"] == "reach"  # read from the run's config.json
    assert (out / "reconstruction.png").stat().st_size > 1000

    rgb, wrench, action = rollout_windows("reach", 2, cfg.seq_len, 0)
    assert rgb.shape == (2, cfg.seq_len + 1, 3, 84, 84) and action.shape == (2, cfg.seq_len, 3)
    images, z1_mean = agent.reconstruct(rgb, wrench, action,
                                        torch.Generator().manual_seed(0))
    target = rgb.astype(np.float32) / 255.0
    assert summary["recon_mse"] == pytest.approx(float(np.mean((images - target) ** 2)), rel=1e-5)
    mean_mse = float(np.mean((target - target.mean(axis=(0, 1), keepdims=True)) ** 2))
    assert summary["mean_image_mse"] == pytest.approx(mean_mse, rel=1e-6)
    assert summary["posterior_spread"] == pytest.approx(
        float(z1_mean[:, 0].std(axis=0).mean()), rel=1e-5
    )


def test_bad_arguments_say_what_is_wrong(run_folder, tmp_path, capsys):
    run, _, _ = run_folder
    assert "--windows" in user_error(
        capsys, ["viz", "reconstruction", "--checkpoint", str(run), "--windows", "0"])
    assert "no checkpoint file or run folder" in user_error(
        capsys, ["viz", "reconstruction", "--checkpoint", str(tmp_path / "nothing")])
    assert "dimensions" in user_error(
        capsys, ["viz", "reconstruction", "--checkpoint", str(run), "--task", "picking",
                 "--out", str(tmp_path / "v")])

