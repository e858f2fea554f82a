"""`vtt viz outcomes`: where on the table a policy succeeds, from an evaluation's episode records.

Reads final_eval.json (a run folder's, or the file itself; `vtt local --minutes` writes it) or
a saved `vtt eval --json` line, and draws each policy's episodes by their object's start
position, success or failure, with a line from each failure's object to where the hand ended
(`vtt.learning.outcomes`). It prints the success grid over `--bins` x `--bins` cells of the
start positions, the policy's and the random policy's, so that a region the policy never
learned shows as numbers too.
"""

from __future__ import annotations

import argparse
import json

from services.builder import positive_int
from services.errors import UserError

COMMAND = ("viz", "outcomes")
HELP = "plot evaluation episodes by where their object started: success and failure"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", help="a run folder (its final_eval.json), a final_eval.json, "
                                       "or a file holding a `vtt eval --json` line")
    parser.add_argument("--out", required=True, help="the PNG to write")
    parser.add_argument("--bins", type=positive_int, default=3,
                        help="x and y bins of the printed success grid")
    parser.add_argument("--title", default="")


def load_panels(source: str) -> dict[str, list[dict]]:
    """label -> episode records, from a run folder, a final_eval.json or a `vtt eval --json`
    output; ValueError when it holds no episode records."""
    from pathlib import Path

    path = Path(source)
    if path.is_dir():
        path = path / "final_eval.json"
    try:
        text = path.read_text()
        try:
            data = json.loads(text)  # final_eval.json
        except ValueError:  # a saved `vtt eval --json` output: its JSON is the last line
            lines = [ln for ln in text.splitlines() if ln.strip()]
            data = json.loads(lines[-1]) if lines else {}
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from exc
    records = data.get("episode_records") if isinstance(data, dict) else None
    if isinstance(records, dict):  # final_eval.json: {"policy": [...], "random": [...]}
        panels = {k: v for k, v in records.items() if v}
    elif isinstance(records, list):  # vtt eval --json
        panels = {"policy": records}
        if data.get("random_episode_records"):
            panels["random"] = data["random_episode_records"]
    else:
        panels = {}
    if not panels:
        raise ValueError(f"{path} holds no episode records (episode_records): evaluate with "
                         "this version of vtt")
    return panels


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vtt.learning.outcomes import edges, grid_lines, plot_outcomes

    try:
        panels = load_panels(args.source)
        every = [r for records in panels.values() for r in records]
        x_edges, y_edges = edges(every, args.bins)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    for label, records in panels.items():
        wins = sum(bool(r["success"]) for r in records)
        print(f"{label}: success {wins}/{len(records)}; by the object's start x (rows) and y "
              "(columns), successes/episodes:")
        print("\n".join("  " + line for line in grid_lines(records, x_edges, y_edges)))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    plot_outcomes(panels, args.out, args.title)
    print(f"wrote {args.out}")
    return 0
