"""Learning curves: evaluation results and training losses against env steps, each as a CSV
and a PNG plot in the run folder.

`CurveLog`: `eval.csv` gets one row per evaluation and is appended to, so a resumed run
continues the same file. The plot is redrawn from the CSV with matplotlib's Agg backend (no
display needed). `plot_runs` draws several runs on one figure (`vtt viz curves`);
`plot_bands` draws the experiment figure (`vtt experiment`): one panel per task, a mean line
and a std band per fusion.

`TrainLog`, the learner's training log: every loss, averaged over a few updates, in
`train.csv`, and a figure of it, `train.png`, so a finished run shows how it trained
(Prometheus shows only the present).

    log = TrainLog(run_dir, every=20)
    log.add(losses, env_steps=..., learner_step=..., iterations=..., phase="slac", wall_s=...)
    log.plot()          # after each evaluation and at the end

A row holds the means over the last `every` updates of each loss in `TRAIN_COLUMNS` that was
reported (an empty cell where none was: e.g. the SAC terms in pre-training), with the
counters of the last of them (the learner also flushes a shorter row when its phase changes,
so a row never mixes pre-training and SLAC updates). Rows are appended (a resumed run
continues the file, with the same header). Losses outside `TRAIN_COLUMNS` (diagnostics such
as `model/aux_*`) are not logged. `on_row(means, counters)` (optional) hears every row
written: the means by loss name and the counters the row was flushed with (the learner's
TensorBoard events, `vtt.learning.events`). `read_train` reads a train.csv back.
"""

from __future__ import annotations

import csv
import math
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
    # the lines drawn take the colours: an arm with no finished run leaves no gap in them
    labels = sorted({line["label"] for p in panels for line in p["lines"] if line["env_steps"]})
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


TRAIN_COUNTERS = ("env_steps", "learner_step", "iterations", "phase", "wall_s")
TRAIN_COLUMNS = ("model/total", "model/kld", "model/image", "model/reward", "model/contact",
                 "model/align", "sac/critic", "sac/q", "sac/actor", "sac/alpha", "sac/entropy",
                 "alignment/align", "sac/intrinsic", "sac/touch", "alignment/auc", "sac/bc")
# the figure's panels: a title, the columns drawn in it, and whether its y axis is symlog
# (the model's terms fall by orders of magnitude in pre-training and go negative)
TRAIN_PANELS = (("model loss (total)", ("model/total",), True),
                ("model terms", ("model/kld", "model/image", "model/reward"), True),
                ("critic loss", ("sac/critic",), True),
                ("Q (mean over the batch)", ("sac/q",), False),
                ("actor loss (and its BC term)", ("sac/actor", "sac/bc"), False),
                ("temperature and entropy", ("sac/alpha", "sac/entropy"), False))
# drawn only when the run logged it (curiosity.scale > 0; an alignment loss)
CURIOSITY_PANEL = ("touch curiosity", ("sac/intrinsic", "sac/touch"), True)
ALIGNMENT_PANEL = ("alignment head (BCE; AUC on a batch)", ("alignment/align", "alignment/auc"),
                   False)


class TrainLog:
    def __init__(self, run_dir: str | Path, every: int = 20, name: str = "train",
                 on_row=None):
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.every = every
        self.csv_path = Path(run_dir) / f"{name}.csv"
        self.png_path = Path(run_dir) / f"{name}.png"
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}
        self._n = 0
        self.on_row = on_row

    def add(self, losses: dict[str, float], **counters) -> bool:
        """Take one update's losses; every `every` calls a row is written (returns True)."""
        for key, value in losses.items():
            if key in TRAIN_COLUMNS:
                self._sums[key] = self._sums.get(key, 0.0) + float(value)
                self._counts[key] = self._counts.get(key, 0) + 1
        self._n += 1
        if self._n < self.every:
            return False
        self.flush(**counters)
        return True

    def flush(self, **counters) -> None:
        """Write the row of the updates taken since the last one (none: nothing)."""
        if self._n == 0:
            return
        missing = [c for c in TRAIN_COUNTERS if c not in counters]
        if missing:
            raise ValueError(f"a train row needs the counters {missing}")
        row = {c: counters[c] for c in TRAIN_COUNTERS}
        row["wall_s"] = round(float(row["wall_s"]), 2)
        means = {key: self._sums[key] / self._counts[key] for key in TRAIN_COLUMNS
                 if self._counts.get(key)}
        for key, mean in means.items():
            row[key] = f"{mean:.6g}"
        new = not self.csv_path.exists()
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        with self.csv_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=(*TRAIN_COUNTERS, *TRAIN_COLUMNS))
            if new:
                writer.writeheader()
            writer.writerow(row)
        self._sums.clear()
        self._counts.clear()
        self._n = 0
        if self.on_row is not None:
            self.on_row(means, counters)

    def rows(self) -> list[dict]:
        return read_train(self.csv_path) if self.csv_path.exists() else []

    def plot(self, title: str = "") -> Path | None:
        """Redraw train.png from train.csv (atomically); None while it has no rows."""
        rows = self.rows()
        if not rows:
            return None
        plot_train(rows, self.png_path, title)
        return self.png_path


def read_train(csv_path: str | Path) -> list[dict]:
    """The rows of a train CSV: numbers as floats (NaN for an empty cell), `phase` as text."""
    out = []
    with Path(csv_path).open(newline="") as f:
        for r in csv.DictReader(f):
            out.append({k: v if k == "phase" else (float(v) if v != "" else math.nan)
                        for k, v in r.items()})
    return out


def plot_train(rows: list[dict], path: str | Path, title: str = "") -> None:
    """One panel per entry of TRAIN_PANELS against env steps; pre-training rows shaded grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(TRAIN_PANELS)
    for optional, column in ((CURIOSITY_PANEL, "sac/intrinsic"),
                             (ALIGNMENT_PANEL, "alignment/auc")):
        if any(not math.isnan(r.get(column, math.nan)) for r in rows):
            panels.append(optional)
    cols = (len(panels) + 1) // 2
    fig, axes = plt.subplots(2, cols, figsize=(4 * cols, 6))
    steps = [r["env_steps"] for r in rows]
    pre = [r["env_steps"] for r in rows if r["phase"] == "pretrain"]
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (label, keys, symlog) in zip(axes.flat, panels, strict=False):
        for key in keys:  # a column logged in some rows only is drawn through its points
            points = [(x, r[key]) for x, r in zip(steps, rows, strict=True)
                      if not math.isnan(r.get(key, math.nan))]
            ax.plot([x for x, _ in points], [y for _, y in points], lw=1,
                    label=key.split("/")[-1])
        if symlog:
            ax.set_yscale("symlog", linthresh=1.0)
        if pre:
            ax.axvspan(min(pre), max(pre), color="0.9", zorder=0)
        ax.set(title=label, xlabel="env steps")
        if len(keys) > 1:
            ax.legend(fontsize=7)
    if title:
        fig.suptitle(f"{title} (grey: model pre-training)")
    fig.tight_layout()
    save_figure(fig, path, dpi=70)
