"""`vtt viz attention --checkpoint` draws the attention of a learner checkpoint's encoder."""

import json

import torch

from services.cli import main
from services.commands.viz_attention import QUERY_TOKENS, contact_frame
from vtt.agent import SlacAgent
from vtt.config import preset, to_dict
from vtt.learning.checkpoint import save_checkpoint


def test_viz_attention_reads_the_trained_encoder_of_a_run_folder(tmp_path, capsys):
    cfg = preset("cpu", device="cpu")
    agent = SlacAgent(cfg)
    with torch.no_grad():  # make this encoder's attention unlike any random init
        agent.encoder.pos_embed.normal_(0.0, 3.0)
    run = tmp_path / "run"
    save_checkpoint(run / "checkpoints", {"agent": agent.state_dict(),
                                          "counters": {"learner_step": 7},
                                          "config": to_dict(cfg)})
    code = main(["viz", "attention", "--checkpoint", str(run), "--task", "reach",
                 "--steps", "40", "--out", str(tmp_path / "viz"), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["checkpoint"] == str(run)

    rgb, wrench, _, _ = contact_frame("reach", 0, 40)
    encoder = agent.encoder.eval()
    weights = encoder.attention(torch.from_numpy(rgb)[None], torch.from_numpy(wrench)[None])[0]
    names = encoder.token_names
    image = [i for i, n in enumerate(names) if n not in QUERY_TOKENS]
    expected = float(weights[names.index("contact"), image].sum())
    assert abs(summary["contact_to_image"] - expected) < 1e-5
