"""Where on the table a policy succeeds: evaluation episodes by their object's start position.

An evaluation's per-episode records (`vtt.learning.evaluation.episode_records`: seed, success,
length, the object's start xy, the hand's final xyz; final_eval.json holds the policy's and the
random policy's under "episode_records") are grouped two ways:

    grid = success_grid(records, x_edges, y_edges)   # success and count per (x, y) cell
    plot_outcomes({"policy": records, "random": base}, "outcomes.png")

The figure has one panel per policy, seen from above (x away from the robot's base, y to its
left): each episode's object start is a circle, filled green on success and open red on
failure; each failed episode's hand path is drawn in grey from its start to where it ended
(a dot), with a dotted line from there to its object, so that one place all failures go to,
or a hand that stops short, stands out. Records without a path (saved before evaluations kept
one) get only the dotted line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def placed(records: list[dict]) -> list[dict]:
    """The records that know their object's start (tasks without one have none)."""
    return [r for r in records if r.get("object_xy") is not None]


def edges(records: list[dict], bins: int) -> tuple[np.ndarray, np.ndarray]:
    """`bins` equal-width x and y bins spanning the objects' start positions."""
    if bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    xy = np.asarray([r["object_xy"] for r in placed(records)], dtype=float)
    if xy.size == 0:
        raise ValueError("no episode records an object position (object_xy)")
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    hi = np.where(hi > lo, hi, lo + 1e-6)
    return np.linspace(lo[0], hi[0], bins + 1), np.linspace(lo[1], hi[1], bins + 1)


def success_grid(records: list[dict], x_edges, y_edges) -> dict:
    """{"successes", "episodes"}: (len(x_edges)-1, len(y_edges)-1) int arrays counting the
    episodes whose object started in each cell (the last edge inclusive)."""
    x_edges, y_edges = np.asarray(x_edges, float), np.asarray(y_edges, float)
    shape = (len(x_edges) - 1, len(y_edges) - 1)
    wins, count = np.zeros(shape, int), np.zeros(shape, int)
    for r in placed(records):
        x, y = r["object_xy"]
        i = int(np.clip(np.searchsorted(x_edges, x, side="right") - 1, 0, shape[0] - 1))
        j = int(np.clip(np.searchsorted(y_edges, y, side="right") - 1, 0, shape[1] - 1))
        count[i, j] += 1
        wins[i, j] += int(bool(r["success"]))
    return {"successes": wins, "episodes": count}


def grid_lines(records: list[dict], x_edges, y_edges) -> list[str]:
    """The grid as text: one row per x bin, 'successes/episodes' per y bin."""
    g = success_grid(records, x_edges, y_edges)
    head = "x \\ y".ljust(15) + "".join(f"{a:+.2f}..{b:+.2f}".rjust(15)
                                        for a, b in zip(y_edges[:-1], y_edges[1:], strict=True))
    lines = [head]
    for i, (a, b) in enumerate(zip(x_edges[:-1], x_edges[1:], strict=True)):
        cells = "".join(f"{g['successes'][i, j]}/{g['episodes'][i, j]}".rjust(15)
                        for j in range(g["episodes"].shape[1]))
        lines.append(f"{a:.2f}..{b:.2f}".ljust(15) + cells)
    return lines


def plot_outcomes(panels: dict[str, list[dict]], path: str | Path, title: str = "") -> None:
    """One top-down panel per entry of `panels` (label -> records); written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vtt.learning.curves import save_figure

    if not panels:
        raise ValueError("plot_outcomes needs at least one panel")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.4), squeeze=False)
    points = [p for records in panels.values() for r in placed(records)
              for p in (r["object_xy"], (r.get("final_hand") or r["object_xy"])[:2],
                        *(r.get("hand_path") or []))]
    if not points:
        raise ValueError("no episode records an object position (object_xy)")
    lo, hi = np.min(points, axis=0) - 0.03, np.max(points, axis=0) + 0.03
    for ax, (label, records) in zip(axes[0], panels.items(), strict=True):
        rows = placed(records)
        for r in rows:
            if not r["success"] and r.get("final_hand") is not None:
                (x0, y0), (x1, y1) = r["object_xy"], r["final_hand"][:2]
                ax.plot([y0, y1], [x0, x1], color="0.7", lw=0.6, ls=":", zorder=1)
                if r.get("hand_path"):
                    trail = np.asarray(r["hand_path"], dtype=float)
                    ax.plot(trail[:, 1], trail[:, 0], color="0.45", lw=0.7, zorder=1)
                ax.plot(y1, x1, ".", color="0.3", ms=3, zorder=2)
        won = [r["object_xy"] for r in rows if r["success"]]
        lost = [r["object_xy"] for r in rows if not r["success"]]
        if won:
            ax.scatter([p[1] for p in won], [p[0] for p in won], s=28, c="tab:green",
                       label="success", zorder=3)
        if lost:
            ax.scatter([p[1] for p in lost], [p[0] for p in lost], s=28, facecolors="none",
                       edgecolors="tab:red", label="failure", zorder=3)
        rate = np.mean([r["success"] for r in records]) if records else float("nan")
        ax.set_title(f"{label}: success {rate:.2f} over {len(records)}", fontsize=10)
        # seen from above with the robot at the bottom: y (its left) to the left
        ax.set(xlabel="object y (m; + is the robot's left)",
               ylabel="object x (m; + is away from the robot)")
        ax.set_xlim(hi[1], lo[1])  # y decreasing to the right: the robot's left on the left
        ax.set_ylim(lo[0], hi[0])
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=8, frameon=False,
               title="grey: each failure's hand path, dotted to its object",
               title_fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    save_figure(fig, path, dpi=90)
