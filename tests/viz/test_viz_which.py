"""`vtt viz reconstruction` and `vtt viz attention` pick a run's checkpoint as `vtt eval`
does: best.pt when it exists, else latest.pt, `--which best|latest` to choose; a missing run
folder or checkpoint is a one-line error."""

import json

import numpy as np
import pytest
import torch

from services.cli import main
from services.commands.viz_attention import QUERY_TOKENS, contact_frame
from tests.agent.conftest import tiny_config
from tests.conftest import user_error
from vtt.agent import SlacAgent
from vtt.config import to_dict
from vtt.learning.checkpoint import save_best, save_checkpoint

BEST_STEP, LATEST_STEP = 4, 9


def _agent(scale: float) -> SlacAgent:
    agent = SlacAgent(tiny_config())
    with torch.no_grad():  # attention unlike the other checkpoint's and any random init
        agent.encoder.pos_embed.normal_(0.0, scale, generator=torch.Generator().manual_seed(7))
    return agent


@pytest.fixture
def run_folder(tmp_path):
    """A run folder with best.pt (learner step 4) and a later latest.pt (step 9)."""
    cfg = tiny_config()
    best, latest = _agent(3.0), _agent(0.3)
    run = tmp_path / "run"
    save_best(run / "checkpoints", {
        "agent": best.state_dict(), "counters": {"learner_step": BEST_STEP},
        "config": to_dict(cfg),
        "best": {"success_rate": 0.5, "mean_return": 1.0, "env_steps": 40,
                 "learner_step": BEST_STEP}})
    save_checkpoint(run / "checkpoints", {"agent": latest.state_dict(),
                                          "counters": {"learner_step": LATEST_STEP},
                                          "config": to_dict(cfg)})
    (run / "config.json").write_text(json.dumps({"local": {"task": "reach"}}))
    return run, best, latest


def _summary(capsys, argv) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_viz_reconstruction_takes_best_then_latest(run_folder, tmp_path, capsys):
    run, _, _ = run_folder
    base = ["viz", "reconstruction", "--checkpoint", str(run), "--windows", "1",
            "--out", str(tmp_path / "viz"), "--json"]
    default = _summary(capsys, base)
    assert default["which"] == "best" and default["learner_step"] == BEST_STEP
    assert default["checkpoint_file"].endswith("checkpoints/best.pt")
    assert default["checkpoint"] == str(run)
    latest = _summary(capsys, [*base, "--which", "latest"])
    assert latest["which"] == "latest" and latest["learner_step"] == LATEST_STEP
    assert latest["checkpoint_file"].endswith("checkpoints/latest.pt")
    assert latest["recon_mse"] != default["recon_mse"]  # really another model
    # --which best on the checkpoints/ folder: the same file as the default
    best = _summary(capsys, [*base[:3], str(run / "checkpoints"), *base[4:], "--which", "best"])
    assert best["learner_step"] == BEST_STEP and best["recon_mse"] == default["recon_mse"]


def test_viz_reconstruction_without_best_uses_latest_and_errors_are_one_line(
        run_folder, tmp_path, capsys):
    run, _, _ = run_folder
    (run / "checkpoints" / "best.pt").unlink()
    out = ["--windows", "1", "--out", str(tmp_path / "viz"), "--json"]
    summary = _summary(capsys, ["viz", "reconstruction", "--checkpoint", str(run), *out])
    assert summary["which"] == "latest" and summary["learner_step"] == LATEST_STEP
    message = user_error(capsys, ["viz", "reconstruction", "--checkpoint", str(run),
                              "--which", "best", *out])
    assert message.startswith("vtt viz reconstruction: error: no best.pt in ")
    message = user_error(capsys, ["viz", "reconstruction", "--checkpoint", str(tmp_path / "gone"),
                              *out])
    assert message == (f"vtt viz reconstruction: error: no checkpoint file or run folder at "
                       f"{tmp_path / 'gone'}")
    empty = tmp_path / "empty"
    (empty / "checkpoints").mkdir(parents=True)
    message = user_error(capsys, ["viz", "reconstruction", "--checkpoint", str(empty), *out])
    assert message.startswith("vtt viz reconstruction: error: no latest.pt in ")
    message = user_error(capsys, ["viz", "reconstruction", "--checkpoint",
                              str(run / "checkpoints" / "latest.pt"), "--which", "latest", *out])
    assert "--which applies to a run folder" in message
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    message = user_error(capsys, ["viz", "reconstruction", "--checkpoint", str(bad), *out])
    assert message.startswith(f"vtt viz reconstruction: error: cannot read the checkpoint {bad}: ")


def _contact_to_image(agent: SlacAgent, rgb, wrench) -> float:
    encoder = agent.encoder.eval()
    weights = encoder.attention(torch.from_numpy(rgb)[None], torch.from_numpy(wrench)[None])[0]
    names = encoder.token_names
    image = [i for i, n in enumerate(names) if n not in QUERY_TOKENS]
    return float(weights[names.index("contact"), image].sum())


def test_viz_attention_takes_best_then_latest(run_folder, tmp_path, capsys):
    run, best, latest = run_folder
    base = ["viz", "attention", "--checkpoint", str(run), "--task", "reach", "--steps", "5",
            "--out", str(tmp_path / "viz"), "--json"]
    rgb, wrench, _, _ = contact_frame("reach", 0, 5)
    expect_best = _contact_to_image(best, rgb, wrench)
    expect_latest = _contact_to_image(latest, rgb, wrench)
    assert not np.isclose(expect_best, expect_latest)
    default = _summary(capsys, base)
    assert default["which"] == "best" and default["checkpoint_file"].endswith("best.pt")
    assert default["contact_to_image"] == pytest.approx(expect_best, abs=1e-5)
    chosen = _summary(capsys, [*base, "--which", "latest"])
    assert chosen["which"] == "latest"
    assert chosen["contact_to_image"] == pytest.approx(expect_latest, abs=1e-5)
    (run / "checkpoints" / "best.pt").unlink()
    fallback = _summary(capsys, base)
    assert fallback["which"] == "latest"
    assert fallback["contact_to_image"] == pytest.approx(expect_latest, abs=1e-5)
    message = user_error(capsys, [*base, "--which", "best"])
    assert message.startswith("vtt viz attention: error: no best.pt in ")
    message = user_error(capsys, ["viz", "attention", "--checkpoint", str(tmp_path / "gone")])
    assert message == ("vtt viz attention: error: no checkpoint file or run folder at "
                       f"{tmp_path / 'gone'}")
    message = user_error(capsys, ["viz", "attention", "--which", "latest"])
    assert "--which needs --checkpoint" in message
