"""`vtt viz curves`: several runs' evaluation curves on one figure (seeds, fusions, ablations).

Reads each run folder's `eval.csv` (and `baseline.json`, the random policy on that run's
evaluation episodes) and draws success rate and mean return against env steps, one line per
run, each run's random baseline dashed in the same colour (`vtt.learning.curves.plot_runs`,
which also draws a run's own `eval.png`). Labels default to the folder
names; `--labels` gives others. Runs without an `eval.csv`, or with an empty one, are refused
by name.
"""

from __future__ import annotations

import argparse
import json

from services.errors import UserError

COMMAND = ("viz", "curves")
HELP = "plot the eval curves of several run folders on one figure"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", help="run folders (each with an eval.csv)")
    parser.add_argument("--labels", nargs="+", default=None, help="one label per run")
    parser.add_argument("--title", default="")
    parser.add_argument("--out", required=True, help="the PNG to write")


def load(run_dirs: list[str]) -> list[dict]:
    """[{"rows": eval rows, "baseline": dict or None}] per run folder; ValueError names a
    folder without evaluations."""
    from pathlib import Path

    from vtt.learning.curves import CurveLog

    runs = []
    for folder in run_dirs:
        path = Path(folder)
        rows = CurveLog.read(path / "eval.csv") if (path / "eval.csv").exists() else []
        if not rows:
            raise ValueError(f"{folder}: no evaluations (eval.csv missing or empty)")
        base = path / "baseline.json"
        runs.append({"rows": rows,
                     "baseline": json.loads(base.read_text()) if base.exists() else None})
    return runs


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vtt.learning.curves import plot_runs

    labels = args.labels or [Path(r).name for r in args.runs]
    if len(labels) != len(args.runs):
        raise UserError(f"--labels gives {len(labels)} labels for {len(args.runs)} runs")
    try:
        runs = load(args.runs)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    plot_runs(runs, labels, args.out, args.title)
    for label, r in zip(labels, runs, strict=True):
        last = r["rows"][-1]
        print(f"{label}: {len(r['rows'])} evaluations, last at {last['env_steps']:.0f} env "
              f"steps: success {last['success_rate']:.2f}, return {last['mean_return']:.1f}")
    print(f"wrote {args.out}")
    return 0
