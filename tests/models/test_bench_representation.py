"""`vtt bench representation` trains the latent model alone and reports what it sees."""

from __future__ import annotations

import json

import pytest

from services.cli import main


def test_reports_a_row_per_interval_against_the_mean_image(capsys):
    code = main(["bench", "representation", "--episodes", "2", "--episode-steps", "12",
                 "--eval-windows", "3", "--steps", "4", "--every", "2", "--threads", "1",
                 "--json"])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["feature_norm"] is True and result["lr"] == 1e-3  # the cpu preset's
    assert [r["step"] for r in result["rows"]] == [2, 4]
    assert result["mean_image_mse"] > 0
    for row in result["rows"]:
        assert row["recon_mse"] > 0 and row["posterior_spread"] >= 0
    # a fresh decoder is far from the frames: the yardstick is not trivially beaten
    assert result["rows"][0]["recon_mse"] > result["mean_image_mse"]


def test_refuses_windows_longer_than_the_episodes():
    with pytest.raises(SystemExit, match="episode-steps"):
        main(["bench", "representation", "--episode-steps", "5", "--steps", "1"])
