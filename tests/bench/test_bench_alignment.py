"""`vtt bench alignment` scores a checkpoint's alignment head on its replay's frames, aligned
against the same images with another episode's wrench."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.alignment import draw_pairs, figures
from services.cli import main
from services.data.demos import record_demos
from services.data.export import source_episodes
from tests.agent.conftest import tiny_config
from tests.conftest import user_error
from vtt.agent import SlacAgent
from vtt.config import to_dict
from vtt.guard import sigmoid
from vtt.learning.checkpoint import save_checkpoint


@pytest.fixture(scope="module")
def demo_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("align") / "demos"
    record_demos("reach", episodes=3, out=out, policy="random",
                 env_overrides={"max_episode_steps": 6}, progress=None)
    return out


def checkpoint(folder, fusion="vtt"):
    cfg = tiny_config(fusion)
    agent = SlacAgent(cfg)
    save_checkpoint(folder / "checkpoints", {"agent": agent.state_dict(),
                                             "counters": {"learner_step": 1},
                                             "config": to_dict(cfg)})
    return agent


def test_partners_come_from_other_episodes_and_cover_them():
    class Ep:
        def __init__(self, k, n):
            self.rgb = np.full((n, 3, 2, 2), k, np.uint8)
            self.wrench = np.full((n, 6), k, np.float32)
            self.contact = np.arange(n) % 2 == 0

    episodes = [Ep(0, 3), Ep(1, 5), Ep(2, 1)]
    pairs = draw_pairs(episodes, 3000, np.random.default_rng(0))
    assert (pairs["episode"] != pairs["partner_episode"]).all()
    assert (pairs["rgb"][:, 0, 0, 0] == pairs["episode"]).all()
    assert (pairs["wrench"][:, 0] == pairs["episode"]).all()
    assert (pairs["partner_wrench"][:, 0] == pairs["partner_episode"]).all()
    # frames uniform over all 9: episode shares 3/9, 5/9, 1/9
    share = np.bincount(pairs["episode"], minlength=3) / 3000
    assert share == pytest.approx([3 / 9, 5 / 9, 1 / 9], abs=0.03)
    # a frame of episode 1 pairs with the 4 frames of episodes 0 and 2: 3/4 and 1/4
    of_1 = pairs["partner_episode"][pairs["episode"] == 1]
    assert np.mean(of_1 == 0) == pytest.approx(0.75, abs=0.04)
    with pytest.raises(ValueError, match="two episodes"):
        draw_pairs(episodes[:1], 4, np.random.default_rng(0))


def test_figures_of_a_perfect_a_chance_and_an_inverted_head():
    disagree = np.array([True, False, True, False])
    perfect = figures(np.full(4, 0.9), np.full(4, 0.1), disagree)
    assert perfect["auc"] == 1.0 and perfect["auc_contact_disagree"] == 1.0
    assert perfect["bce"] == pytest.approx(-math.log(0.9))
    assert perfect["contact_disagree_share"] == 0.5
    chance = figures(np.full(4, 0.5), np.full(4, 0.5), disagree)
    assert chance["auc"] == 0.5 and chance["bce"] == pytest.approx(math.log(2))
    inverted = figures(np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.9, 0.8, 0.3, 0.2]),
                       np.array([True, True, False, False]))
    assert inverted["auc_contact_disagree"] == 0.0  # the two disagreeing pairs score above
    # against 0.3: 0.3 ties, 0.4 wins (1.5); against 0.2: 0.2 ties, 0.3 and 0.4 win (2.5)
    assert inverted["auc_contact_agree"] == pytest.approx((1.5 + 2.5) / 8)


def test_the_command_scores_the_pairs_it_draws(demo_set, tmp_path, capsys):
    run = tmp_path / "run"
    agent = checkpoint(run)
    png = tmp_path / "hist.png"
    code = main(["bench", "alignment", "--checkpoint", str(run), "--data", str(demo_set),
                 "--pairs", "40", "--seed", "3", "--plot", str(png), "--json"])
    assert code == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["task"] == "reach" and got["episodes"] == 3 and got["pairs"] == 40
    assert png.stat().st_size > 1000

    _, episodes, _ = source_episodes(demo_set)
    pairs = draw_pairs(episodes, 40, np.random.default_rng(3))
    p_al = sigmoid(agent.align_logits(pairs["rgb"], pairs["wrench"]))
    p_mis = sigmoid(agent.align_logits(pairs["rgb"], pairs["partner_wrench"]))
    want = figures(p_al, p_mis, pairs["contact"] != pairs["partner_contact"])
    for key, value in want.items():
        assert got[key] == pytest.approx(value, abs=1e-6), key
    assert p_al.shape == (40,) and not np.allclose(p_al, p_mis)  # the wrench reaches the head


def test_bad_inputs_are_one_line_errors(demo_set, tmp_path, capsys):
    concat = tmp_path / "concat"
    checkpoint(concat, "concat")
    assert "no alignment head" in user_error(
        capsys, ["bench", "alignment", "--checkpoint", str(concat), "--data", str(demo_set)])
    run = tmp_path / "run"
    checkpoint(run)
    assert "neither a demonstration set" in user_error(
        capsys, ["bench", "alignment", "--checkpoint", str(run)])  # the run has no replay
    one = tmp_path / "one"
    record_demos("reach", episodes=1, out=one, policy="random",
                 env_overrides={"max_episode_steps": 4}, progress=None)
    assert "two episodes" in user_error(
        capsys, ["bench", "alignment", "--checkpoint", str(run), "--data", str(one)])
