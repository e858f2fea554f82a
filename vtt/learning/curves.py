"""Learning curves: evaluation results against env steps, as a CSV and a PNG plot.

The CSV (`eval.csv` in the run folder) gets one row per evaluation and is appended to, so a
resumed run continues the same file. The plot is redrawn from the CSV with matplotlib's Agg
backend (no display needed). `plot_runs` draws several runs on one figure (`vtt viz curves`);
`plot_bands` draws the experiment figure (`vtt experiment`): one panel per task, a mean line
and a std band per fusion.
"""

from __future__ import annotations

import csv
import textwrap
from pathlib import Path

FIELDS = ("env_steps", "learner_step", "weights_version", "success_rate", "mean_return",
          "episodes", "wall_s")


class CurveLog:
    def __init__(self, run_dir: str | Path, name: str = "eval"):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.run_dir / f"{name}.csv"
        self.png_path = self.run_dir / f"{name}.png"

    def append(self, row: dict) -> None:
        missing = [f for f in FIELDS if f not in row]
        if missing:
            raise ValueError(f"curve row lacks {missing}; needs {FIELDS}")
        new = not self.csv_path.exists()
        with self.csv_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=FIELDS, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)

    def rows(self) -> list[dict]:
        return self.read(self.csv_path) if self.csv_path.exists() else []

    @staticmethod
    def read(csv_path: str | Path) -> list[dict]:
        """The rows of an eval CSV, as floats."""
        with Path(csv_path).open(newline="") as f:
            return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]

    def plot(self, title: str = "", baseline: dict | None = None) -> Path:
        """Redraw the PNG; `baseline` ({"success_rate", "mean_return"} of a random policy on
        the same evaluation episodes) is drawn as a dashed line on both panels."""
        plot_runs([{"rows": self.rows(), "baseline": baseline}], [None], self.png_path, title)
        return self.png_path


def save_figure(fig, path: str | Path, dpi: int) -> None:
    """Write `fig` as a PNG atomically (a reader never sees half a file) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(path)


def plot_runs(runs: list[dict], labels: list, path: str | Path, title: str = "") -> None:
    """Success rate and mean return against env steps, one line per run ({"rows": eval rows,
    "baseline": dict or None}), each run's random baseline dashed in its colour; the PNG is
    written atomically (a reader never sees half a file)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5))
    for i, (run, label) in enumerate(zip(runs, labels, strict=True)):
        colour = f"C{i % 10}"
        steps = [r["env_steps"] for r in run["rows"]]
        for ax, key in ((ax1, "success_rate"), (ax2, "mean_return")):
            ax.plot(steps, [r[key] for r in run["rows"]], marker="o", color=colour, label=label)
            if run["baseline"] is not None:
                ax.axhline(run["baseline"][key], color=colour, linestyle="--", lw=1,
                           label="random policy" if label is None else None)
    ax1.set(xlabel="env steps", ylabel="eval success rate", ylim=(-0.05, 1.05))
    ax2.set(xlabel="env steps", ylabel="eval mean return")
    if ax1.get_legend_handles_labels()[0]:
        named = any(label is not None for label in labels)
        ax1.legend(loc="best", fontsize=8, title_fontsize=8,
                   title="dashed: random policy" if named else None)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=80)


def plot_bands(panels: list[dict], path: str | Path, title: str = "") -> None:
    """Success rate against env steps, one panel per entry of `panels` ({"title", "lines":
    [{"label", "env_steps", "mean", "std", "seeds"}], "baseline": random success or None}):
    each line its mean with a +-1 std band, the baseline dashed; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if not panels:
        raise ValueError("plot_bands needs at least one panel")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.6), squeeze=False)
    labels = sorted({line["label"] for p in panels for line in p["lines"]})
    colours = {label: f"C{i % 10}" for i, label in enumerate(labels)}
    for ax, panel in zip(axes[0], panels, strict=True):
        for line in panel["lines"]:
            if not line["env_steps"]:
                continue
            x, m, s = (np.asarray(line[k], dtype=float) for k in ("env_steps", "mean", "std"))
            c = colours[line["label"]]
            ax.plot(x, m, color=c, marker="o", ms=3,
                    label=f"{line['label']} ({line['seeds']} seed{'s' if line['seeds'] != 1 else ''})")
            ax.fill_between(x, np.clip(m - s, 0, 1), np.clip(m + s, 0, 1), color=c, alpha=0.2,
                            lw=0)
        if panel.get("baseline") is not None:
            ax.axhline(panel["baseline"], color="grey", linestyle="--", lw=1,
                       label="random policy")
        ax.set(title=panel["title"], xlabel="env steps", ylabel="eval success rate",
               ylim=(-0.05, 1.05))
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    if title:  # wrapped to the figure's width (about 9 characters an inch at its size)
        fig.suptitle(textwrap.fill(title, width=int(9 * 4.5 * len(panels))), fontsize=11)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
