"""`vtt viz outcomes`: the success grid by object start, the sources it reads, its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.cli import main
from services.commands.viz_outcomes import load_panels
from vtt.learning.outcomes import edges, grid_lines, success_grid


def _record(x, y, success, hand=(0.5, 0.0, 0.01), path=None):
    return {"seed": 0, "success": success, "return": 0.0, "length": 5, "object_xy": [x, y],
            "final_hand": list(hand), "hand_path": path}


def test_success_grid_counts_each_episode_in_its_cell_edges_included():
    records = [_record(0.40, -0.20, True), _record(0.65, 0.20, False),
               _record(0.60, 0.15, True), _record(0.41, 0.19, False),
               {"seed": 9, "success": True, "object_xy": None}]  # no object: left out
    x_edges, y_edges = edges(records, 2)
    np.testing.assert_allclose(x_edges, [0.40, 0.525, 0.65])
    np.testing.assert_allclose(y_edges, [-0.20, 0.0, 0.20])
    g = success_grid(records, x_edges, y_edges)
    assert g["episodes"].tolist() == [[1, 1], [0, 2]]
    assert g["successes"].tolist() == [[1, 0], [0, 1]]
    lines = grid_lines(records, x_edges, y_edges)
    assert lines[1].split()[1:] == ["1/1", "0/1"] and lines[2].split()[1:] == ["0/0", "1/2"]


def test_edges_refuses_records_without_positions():
    with pytest.raises(ValueError, match="object position"):
        edges([{"success": True, "object_xy": None}], 3)


def test_load_panels_reads_final_eval_and_vtt_eval_json(tmp_path):
    final = {"episode_records": {"policy": [_record(0.5, 0.0, True)],
                                 "random": [_record(0.5, 0.0, False)]}}
    (tmp_path / "final_eval.json").write_text(json.dumps(final, indent=2))  # as written
    assert set(load_panels(str(tmp_path))) == {"policy", "random"}  # a run folder
    line = {"episode_records": [_record(0.5, 0.1, True)],
            "random_episode_records": [_record(0.5, 0.1, False)]}
    saved = tmp_path / "eval.jsonl"
    saved.write_text("eval reach: ...\n" + json.dumps(line) + "\n")  # the last line is read
    panels = load_panels(str(saved))
    assert panels["policy"][0]["success"] and not panels["random"][0]["success"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps({"final_eval_success": 0.5}))
    with pytest.raises(ValueError, match="no episode records"):
        load_panels(str(old))


def test_command_writes_the_figure_and_reports_bad_sources(tmp_path, capsys):
    rng = np.random.default_rng(0)
    path = [[0.5, 0.0], [0.47, -0.03], [0.45, -0.05]]  # odd records: saved without a path
    records = [_record(float(x), float(y), bool(x > 0.5), hand=(0.45, -0.05, 0.005),
                       path=path if i % 2 == 0 else None)
               for i, (x, y) in enumerate(rng.uniform((0.4, -0.2), (0.65, 0.2), (30, 2)))]
    (tmp_path / "final_eval.json").write_text(json.dumps(
        {"episode_records": {"policy": records, "random": records[:10]}}))
    out = tmp_path / "fig" / "outcomes.png"
    assert main(["viz", "outcomes", str(tmp_path), "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    text = capsys.readouterr().out
    wins = sum(r["success"] for r in records)
    assert f"policy: success {wins}/30" in text and "random: success" in text
    assert main(["viz", "outcomes", str(tmp_path / "missing"), "--out", str(out)]) != 0
    assert "cannot read" in capsys.readouterr().err
