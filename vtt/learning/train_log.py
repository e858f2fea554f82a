"""The learner's training log: every loss, averaged over a few updates, in `train.csv`, and
a figure of it, `train.png`, so a finished run shows how it trained (Prometheus shows only
the present).

    log = TrainLog(run_dir, every=20)
    log.add(losses, env_steps=..., learner_step=..., iterations=..., phase="slac", wall_s=...)
    log.plot()          # after each evaluation and at the end

A row holds the means over the last `every` updates of each loss in `COLUMNS` that was
reported (an empty cell where none was: e.g. the SAC terms in pre-training), with the
counters of the last of them (the learner also flushes a shorter row when its phase
changes, so a row never mixes pre-training and SLAC updates). Rows are appended (a resumed run continues the file, with the
same header). Losses outside `COLUMNS` (diagnostics such as `model/aux_*`) are not logged.
`on_row(means, counters)` (optional) hears every row written: the means by loss name and the
counters the row was flushed with (the learner's TensorBoard events, `vtt.learning.events`).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

COUNTERS = ("env_steps", "learner_step", "iterations", "phase", "wall_s")
COLUMNS = ("model/total", "model/kld", "model/image", "model/reward", "model/contact",
           "model/align", "sac/critic", "sac/q", "sac/actor", "sac/alpha", "sac/entropy",
           "alignment/align", "sac/intrinsic", "sac/touch", "alignment/auc", "sac/bc")
# the figure's panels: a title, the columns drawn in it, and whether its y axis is symlog
# (the model's terms fall by orders of magnitude in pre-training and go negative)
PANELS = (("model loss (total)", ("model/total",), True),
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
            if key in COLUMNS:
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
        missing = [c for c in COUNTERS if c not in counters]
        if missing:
            raise ValueError(f"a train row needs the counters {missing}")
        row = {c: counters[c] for c in COUNTERS}
        row["wall_s"] = round(float(row["wall_s"]), 2)
        means = {key: self._sums[key] / self._counts[key] for key in COLUMNS
                 if self._counts.get(key)}
        for key, mean in means.items():
            row[key] = f"{mean:.6g}"
        new = not self.csv_path.exists()
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        with self.csv_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=(*COUNTERS, *COLUMNS))
            if new:
                writer.writeheader()
            writer.writerow(row)
        self._sums.clear()
        self._counts.clear()
        self._n = 0
        if self.on_row is not None:
            self.on_row(means, counters)

    def rows(self) -> list[dict]:
        return read(self.csv_path) if self.csv_path.exists() else []

    def plot(self, title: str = "") -> Path | None:
        """Redraw train.png from train.csv (atomically); None while it has no rows."""
        rows = self.rows()
        if not rows:
            return None
        plot_train(rows, self.png_path, title)
        return self.png_path


def read(csv_path: str | Path) -> list[dict]:
    """The rows of a train CSV: numbers as floats (NaN for an empty cell), `phase` as text."""
    out = []
    with Path(csv_path).open(newline="") as f:
        for r in csv.DictReader(f):
            out.append({k: v if k == "phase" else (float(v) if v != "" else math.nan)
                        for k, v in r.items()})
    return out


def plot_train(rows: list[dict], path: str | Path, title: str = "") -> None:
    """One panel per entry of PANELS against env steps; pre-training rows shaded grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vtt.learning.curves import save_figure

    panels = list(PANELS)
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
