"""Learning curves: evaluation results against env steps, as a CSV and a PNG plot.

The CSV (`eval.csv` in the run folder) gets one row per evaluation and is appended to, so a
resumed run continues the same file. The plot is redrawn from the CSV with matplotlib's Agg
backend (no display needed).
"""

from __future__ import annotations

import csv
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
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        rows = self.rows()
        steps = [r["env_steps"] for r in rows]
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5))
        ax1.plot(steps, [r["success_rate"] for r in rows], marker="o")
        ax1.set_xlabel("env steps")
        ax1.set_ylabel("eval success rate")
        ax1.set_ylim(-0.05, 1.05)
        ax2.plot(steps, [r["mean_return"] for r in rows], marker="o", color="tab:orange")
        ax2.set_xlabel("env steps")
        ax2.set_ylabel("eval mean return")
        if baseline is not None:
            for ax, key in ((ax1, "success_rate"), (ax2, "mean_return")):
                ax.axhline(baseline[key], color="grey", linestyle="--", label="random policy")
                ax.legend(loc="best", fontsize=8)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        tmp = self.png_path.with_name(f".{self.png_path.name}.tmp.png")
        fig.savefig(tmp, dpi=80)
        plt.close(fig)
        tmp.replace(self.png_path)
        return self.png_path
