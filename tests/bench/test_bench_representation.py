"""`vtt bench representation` trains the latent model alone and reports what it sees."""

from __future__ import annotations

import json

from services.cli import main
from tests.conftest import user_error


def test_reports_a_row_per_interval_against_the_mean_image(capsys):
    code = main(["bench", "representation", "--episodes", "2", "--episode-steps", "12",
                 "--eval-windows", "3", "--steps", "4", "--every", "2", "--threads", "1",
                 "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["lr"] == 1e-3 and result["patch_init"] == "linear"  # the cpu preset's
    # steps 3 and 4 come after the first report; step 4's losses are the last row's
    last = result["rows"][-1]
    assert result["worst_loss_after_first_report"] >= last["image"] + last["kld"]
    assert [r["step"] for r in result["rows"]] == [2, 4]
    assert result["mean_image_mse"] > 0
    for row in result["rows"]:
        assert row["recon_mse"] > 0 and row["posterior_spread"] >= 0
    # a fresh decoder is far from the frames: the yardstick is not trivially beaten
    assert result["rows"][0]["recon_mse"] > result["mean_image_mse"]
    # the moving part is where the mean frame is wrong: its error there exceeds its overall one
    assert 0 < result["moving_fraction"] < 1
    assert result["moving_mean_image_mse"] > result["mean_image_mse"]
    assert all(r["moving_recon_mse"] > 0 for r in result["rows"])


def test_refuses_windows_longer_than_the_episodes(capsys):
    message = user_error(capsys, ["bench", "representation", "--episode-steps", "5",
                                  "--steps", "1"])
    assert "episode-steps" in message


def test_the_lr_and_config_overrides_reach_the_agent(capsys):
    code = main(["bench", "representation", "--episodes", "2", "--episode-steps", "12",
                 "--eval-windows", "2", "--steps", "1", "--every", "1", "--threads", "1",
                 "--lr", "2e-3", "--set", "fusion.patch_init=conv",
                 "--set", "fusion.center_patches=false", "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (result["lr"], result["patch_init"], result["center_patches"]) == (2e-3, "conv", False)
    assert result["worst_loss_after_first_report"] is None  # no step after the first report
