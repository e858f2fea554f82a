"""`vtt viz curves`: several runs' evaluation curves on one figure (seeds, fusions, ablations).

Reads each run folder's `eval.csv` (and `baseline.json`, the random policy on that run's
evaluation episodes) and draws success rate and mean return against env steps, one line per
run, each run's random baseline dashed in the same colour. Labels default to the folder
names; `--labels` gives others. Runs without an `eval.csv`, or with an empty one, are refused
by name.
"""

from __future__ import annotations

import argparse
import json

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

    from services.learner.curves import CurveLog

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


def plot(runs: list[dict], labels: list[str], out: str, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5))
    for i, (run, label) in enumerate(zip(runs, labels, strict=True)):
        colour = f"C{i % 10}"
        steps = [r["env_steps"] for r in run["rows"]]
        ax1.plot(steps, [r["success_rate"] for r in run["rows"]], marker="o", color=colour,
                 label=label)
        ax2.plot(steps, [r["mean_return"] for r in run["rows"]], marker="o", color=colour,
                 label=label)
        if run["baseline"] is not None:
            ax1.axhline(run["baseline"]["success_rate"], color=colour, linestyle="--", lw=1)
            ax2.axhline(run["baseline"]["mean_return"], color=colour, linestyle="--", lw=1)
    ax1.set(xlabel="env steps", ylabel="eval success rate", ylim=(-0.05, 1.05))
    ax2.set(xlabel="env steps", ylabel="eval mean return")
    ax1.legend(loc="best", fontsize=8, title="dashed: random policy", title_fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    labels = args.labels or [Path(r).name for r in args.runs]
    if len(labels) != len(args.runs):
        raise SystemExit(f"--labels gives {len(labels)} labels for {len(args.runs)} runs")
    try:
        runs = load(args.runs)
    except ValueError as exc:
        raise SystemExit(str(exc)) from exc
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    plot(runs, labels, args.out, args.title)
    for label, r in zip(labels, runs, strict=True):
        last = r["rows"][-1]
        print(f"{label}: {len(r['rows'])} evaluations, last at {last['env_steps']:.0f} env "
              f"steps: success {last['success_rate']:.2f}, return {last['mean_return']:.1f}")
    print(f"wrote {args.out}")
    return 0
