"""The project's import graph (vtt/, services/, proto/, bench/) has no circle, counting the
imports inside functions and under TYPE_CHECKING too: a circle Python tolerates is still one
a reader has to untangle (issue 33)."""

from __future__ import annotations

from pathlib import Path

from tests.models.test_models_import_graph import find_cycle, import_graph

ROOT = Path(__file__).resolve().parents[1]


def test_the_project_has_no_import_circle():
    graph = import_graph(("vtt", "services", "proto", "bench"), ROOT)
    assert "services.launch.up" in graph and "services.run_spec" in graph["services.launch.up"]
    cycle = find_cycle(graph)
    assert cycle is None, " -> ".join(cycle)
