"""`vtt viz curves`: several runs on one figure; a run without evaluations is refused."""

from __future__ import annotations

from tests.conftest import user_error
from vtt.learning.curves import CurveLog


def test_viz_curves_overlays_runs_and_refuses_a_run_without_evaluations(tmp_path, capsys):
    import json as _json

    from services.cli import main

    for name, success in (("a", (0.1, 0.5)), ("b", (0.2, 0.3))):
        log = CurveLog(tmp_path / name)
        for steps, rate in zip((1000, 2000), success, strict=True):
            log.append({"env_steps": steps, "learner_step": steps, "weights_version": 1,
                        "success_rate": rate, "mean_return": 10 * rate, "episodes": 5,
                        "wall_s": 1.0})
    (tmp_path / "a" / "baseline.json").write_text(_json.dumps(
        {"success_rate": 0.2, "mean_return": -1.0}))
    out = tmp_path / "fig" / "both.png"
    assert main(["viz", "curves", str(tmp_path / "a"), str(tmp_path / "b"), "--labels",
                 "seed 0", "seed 1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "seed 0: 2 evaluations, last at 2000 env steps: success 0.50, return 5.0" in text
    assert "seed 1: 2 evaluations" in text and "success 0.30" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "empty").mkdir()
    assert "empty: no evaluations" in user_error(
        capsys, ["viz", "curves", str(tmp_path / "a"), str(tmp_path / "empty"), "--out", str(out)])
    assert "1 labels for 2 runs" in user_error(
        capsys, ["viz", "curves", str(tmp_path / "a"), str(tmp_path / "b"), "--labels", "x",
                 "--out", str(out)])
