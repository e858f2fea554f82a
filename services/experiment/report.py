"""An experiment's results: the finished runs' evaluations as table.md, table.json and the
success-against-env-steps figure."""

from __future__ import annotations

import json
import sys

import numpy as np

from services.experiment.spec import FIGURE, THRESHOLDS, Run, Spec
from vtt.learning.checkpoint import write_json
from vtt.learning.curves import CurveLog, plot_bands


# ---------------------------------------------------------------------------------- results
def steps_to(rows: list[dict], threshold: float) -> float | None:
    """Env steps of the first evaluation at or above `threshold` success (None: never)."""
    for r in sorted(rows, key=lambda r: r["env_steps"]):
        if r["success_rate"] >= threshold:
            return float(r["env_steps"])
    return None


def success_at(rows: list[dict], step: float) -> float | None:
    """A seed's periodic eval success at `step` env steps, linearly interpolated between the
    evaluations around it (an evaluation runs once the env steps pass its multiple, a few
    steps late); None outside the evaluated range."""
    rows = sorted(rows, key=lambda r: r["env_steps"])
    if not rows or not rows[0]["env_steps"] <= step <= rows[-1]["env_steps"]:
        return None
    return float(np.interp(step, [r["env_steps"] for r in rows],
                           [r["success_rate"] for r in rows]))


def mean_success(rows: list[dict]) -> float | None:
    """The area under a seed's success curve over its evaluated env steps, divided by their
    span: the mean success over the run (None with fewer than two evaluations)."""
    rows = sorted(rows, key=lambda r: r["env_steps"])
    if len(rows) < 2 or rows[-1]["env_steps"] <= rows[0]["env_steps"]:
        return None
    x = np.array([r["env_steps"] for r in rows], dtype=float)
    y = np.array([r["success_rate"] for r in rows], dtype=float)
    return float(((y[1:] + y[:-1]) * np.diff(x)).sum() / 2.0 / (x[-1] - x[0]))


def mark_steps(spec: Spec, results: list[dict]) -> list[int]:
    """The table's env-step columns: every `spec.marks` steps up to the budget (the step
    budget, or with a wall-clock budget the most env steps a run reached), the budget too."""
    top = spec.steps if spec.steps is not None else max(
        (int(r["final"].get("env_steps", 0)) for r in results), default=0)
    marks = list(range(spec.marks, top + 1, spec.marks))
    if top > 0 and (not marks or marks[-1] != top):
        marks.append(top)
    return marks


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0


def mean_curve(curves: list[list[dict]]) -> dict:
    """Success against env steps, mean and std over seeds: each seed's periodic evaluations
    linearly interpolated onto the steps of all seeds within the range they all cover."""
    curves = [sorted(c, key=lambda r: r["env_steps"]) for c in curves if c]
    if not curves:
        return {"env_steps": [], "mean": [], "std": [], "seeds": 0}
    lo = max(c[0]["env_steps"] for c in curves)
    hi = min(c[-1]["env_steps"] for c in curves)
    grid = sorted({r["env_steps"] for c in curves for r in c if lo <= r["env_steps"] <= hi})
    ys = np.array([np.interp(grid, [r["env_steps"] for r in c], [r["success_rate"] for r in c])
                   for c in curves])
    std = ys.std(axis=0, ddof=1) if len(curves) > 1 else np.zeros(len(grid))
    return {"env_steps": [float(x) for x in grid], "mean": ys.mean(axis=0).tolist(),
            "std": std.tolist(), "seeds": len(curves)}


def collect(runs: list[Run]) -> list[dict]:
    """Per-run results of the finished runs: final_eval.json and the eval.csv rows."""
    out = []
    for run in runs:
        if not run.finished:
            continue
        final = json.loads((run.folder / "final_eval.json").read_text())
        csv_path = run.folder / "eval.csv"
        rows = CurveLog.read(csv_path) if csv_path.exists() else []
        base_path = run.folder / "baseline.json"
        baseline = json.loads(base_path.read_text()) if base_path.exists() else None
        summary_path = run.folder / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        out.append({"task": run.task, "fusion": run.fusion, "ablation": run.ablation,
                    "seed": run.seed, "run_dir": str(run.folder), "final": final, "rows": rows,
                    "baseline": baseline, "summary": summary})
    return out


def table(results: list[dict], runs: list[Run], marks: list[int] = ()) -> list[dict]:
    """One row per task x fusion x ablation (in grid order) with the seeds' statistics: the
    final held-out success, the periodic success at each of `marks` env steps, the mean
    success over the run, the env steps to 50% / 80% and to half the final success of the
    task's best arm, and, as context only, the training wall time and iterations/s."""
    groups: dict[tuple, list[dict]] = {}
    planned: dict[tuple, int] = {}
    for run in runs:
        key = (run.task, run.fusion, run.ablation)
        groups.setdefault(key, [])
        planned[key] = planned.get(key, 0) + 1
    for r in results:
        groups[(r["task"], r["fusion"], r["ablation"])].append(r)
    rows = []
    for (task, fusion, ablation), rs in groups.items():
        success = [r["final"]["final_eval_success"] for r in rs]
        ret = [r["final"]["final_eval_return"] for r in rs]
        rand = [r["final"]["random_success"] for r in rs]
        row = {"task": task, "fusion": fusion, "ablation": ablation,
               "seeds": [r["seed"] for r in rs], "runs_planned": planned[(task, fusion,
                                                                          ablation)],
               "final_success_per_seed": success, "env_steps_per_seed":
               [r["final"]["env_steps"] for r in rs],
               "final_eval_episodes": sorted({r["final"]["final_eval_episodes"] for r in rs})}
        row["final_success_mean"], row["final_success_std"] = _mean_std(success)
        row["final_return_mean"], row["final_return_std"] = _mean_std(ret)
        row["random_success_mean"], _ = _mean_std(rand)
        for th in THRESHOLDS:
            per_seed = [steps_to(r["rows"], th) for r in rs]
            reached = [s for s in per_seed if s is not None]
            tag = f"steps_to_{round(th * 100)}"
            row[f"{tag}_per_seed"] = per_seed
            row[f"{tag}_mean"] = _mean_std(reached)[0]
            row[f"{tag}_reached"] = len(reached)
        row["success_at"] = {}
        for m in marks:
            at = [v for v in (success_at(r["rows"], m) for r in rs) if v is not None]
            mean, std = _mean_std(at)
            row["success_at"][str(m)] = {"mean": mean, "std": std, "seeds": len(at)}
        auc = [v for v in (mean_success(r["rows"]) for r in rs) if v is not None]
        row["mean_success_per_seed"] = auc
        row["mean_success_mean"], row["mean_success_std"] = _mean_std(auc)
        wall = [r["final"]["train_wall_s"] for r in rs if r["final"].get("train_wall_s")]
        # SLAC iterations (model + SAC + alignment step, after pre-training) per second of
        # the run's training, from its summary.json
        rate = [r["summary"]["iterations"] / r["summary"]["train_wall_s"] for r in rs
                if r.get("summary", {}).get("train_wall_s") and "iterations" in r["summary"]]
        row["train_wall_s_mean"] = _mean_std(wall)[0]
        row["updates_per_s_mean"] = _mean_std(rate)[0]
        # what the training episodes found (summary.json's actor_* keys, where the run has them)
        found = [r.get("summary", {}) for r in rs]
        row["training_successes_per_seed"] = [f.get("actor_successes") for f in found]
        row["training_episodes_per_seed"] = [f.get("actor_episodes") for f in found]
        touching = [f["actor_touching_share"] for f in found
                    if f.get("actor_touching_share") is not None]
        row["touching_share_mean"], row["touching_share_std"] = _mean_std(touching)
        rows.append(row)
    _steps_to_half_best(rows, groups)
    return rows


def _steps_to_half_best(rows: list[dict], groups: dict[tuple, list[dict]]) -> None:
    """Per task, the env steps each arm's seeds took to reach half the final success of the
    task's best arm (the arm with the highest mean final success); None where no arm left 0."""
    for task in {row["task"] for row in rows}:
        finals = [row["final_success_mean"] for row in rows
                  if row["task"] == task and row["final_success_mean"] is not None]
        best = max(finals, default=0.0)
        for row in rows:
            if row["task"] != task:
                continue
            row["half_best_threshold"] = 0.5 * best if best > 0 else None
            if best <= 0:
                row["steps_to_half_best_per_seed"], row["steps_to_half_best_mean"] = [], None
                row["steps_to_half_best_reached"] = 0
                continue
            rs = groups[(row["task"], row["fusion"], row["ablation"])]
            per_seed = [steps_to(r["rows"], 0.5 * best) for r in rs]
            reached = [s for s in per_seed if s is not None]
            row["steps_to_half_best_per_seed"] = per_seed
            row["steps_to_half_best_mean"] = _mean_std(reached)[0]
            row["steps_to_half_best_reached"] = len(reached)


def _fmt(mean, std, digits=2) -> str:
    return "-" if mean is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def markdown(spec: Spec, rows: list[dict], marks: list[int] = ()) -> str:
    lines = [f"# {spec.name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    budget = (f"{spec.steps:,} env steps per run (`vtt local --steps`): every arm ends at "
              f"the same env steps" if spec.steps is not None else
              f"{spec.minutes:g} min per run (`vtt local --minutes`): a wall-clock budget, "
              f"so the arms' env steps differ with the host's speed")
    lines += [f"Budget: {budget}; preset {spec.preset}; final success = the best checkpoint "
              f"over {spec.final_eval_episodes} held-out episodes; mean ± std over seeds "
              f"(ddof=1). Mean success: the area under the periodic success curve over its "
              f"env steps. Steps to 50% / 80% / half best: the first periodic evaluation at or "
              f"above that success (half best: half the final success of the task's best "
              f"arm), averaged over the seeds that reached it (reached/seeds).", "",
              "| task | fusion | ablation | seeds | final success | random | final return "
              "| mean success | steps to half best | steps to 50% | steps to 80% |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]

    def steps_cell(m, reached, n) -> str:
        return f"{'-' if m is None else f'{m:,.0f}'} ({reached}/{n})"

    for r in rows:
        n = len(r["seeds"])
        cells = [r["task"], r["fusion"], r["ablation"], f"{n}/{r['runs_planned']}",
                 _fmt(r["final_success_mean"], r["final_success_std"]),
                 "-" if r["random_success_mean"] is None else f"{r['random_success_mean']:.2f}",
                 _fmt(r["final_return_mean"], r["final_return_std"], 1),
                 _fmt(r["mean_success_mean"], r["mean_success_std"]),
                 steps_cell(r["steps_to_half_best_mean"], r["steps_to_half_best_reached"], n)]
        for th in THRESHOLDS:
            tag = f"steps_to_{round(th * 100)}"
            cells.append(steps_cell(r[f"{tag}_mean"], r[f"{tag}_reached"], n))
        lines.append("| " + " | ".join(cells) + " |")
    if marks:
        lines += ["", "Periodic eval success at env-step marks (mean ± std over the seeds "
                  "whose evaluations cover the mark), with the training wall time and "
                  "SLAC iterations/s as context (hosts differ; never compared):", "",
                  "| task | fusion | ablation | " + " | ".join(f"{m:,}" for m in marks)
                  + " | train wall (min) | iterations/s |",
                  "| --- | --- | --- | " + " | ".join("---" for _ in marks) + " | --- | --- |"]
        for r in rows:
            cells = [r["task"], r["fusion"], r["ablation"]]
            for m in marks:
                at = r["success_at"].get(str(m), {"mean": None})
                cells.append(_fmt(at["mean"], at.get("std")))
            wall, rate = r["train_wall_s_mean"], r["updates_per_s_mean"]
            cells += ["-" if wall is None else f"{wall / 60:.0f}",
                      "-" if rate is None else f"{rate:.2f}"]
            lines.append("| " + " | ".join(cells) + " |")
    if any(r["touching_share_mean"] is not None for r in rows):
        lines += ["", "What the training episodes found (the actor's own episodes, exploration "
                  "included; summary.json's actor_* keys): successful episodes per seed, and "
                  "the share of steps in contact (mean ± std over the seeds):", "",
                  "| task | fusion | ablation | successful / all training episodes | "
                  "steps in contact |", "| --- | --- | --- | --- | --- |"]
        for r in rows:
            per_seed = ", ".join("-" if s is None else f"{s}/{e}" for s, e in zip(
                r["training_successes_per_seed"], r["training_episodes_per_seed"], strict=True))
            lines.append(f"| {r['task']} | {r['fusion']} | {r['ablation']} | {per_seed} | "
                         f"{_fmt(r['touching_share_mean'], r['touching_share_std'])} |")
    return "\n".join(lines) + "\n"


def figure_baseline(results: list[dict], task: str) -> float | None:
    """The random policy's success for the figure's dashed line: the curves are the periodic
    evaluation's, so it is the random policy on those episodes (each run's baseline.json),
    averaged over the runs; a run without one counts its held-out random success."""
    randoms = [r["baseline"]["success_rate"] if r.get("baseline") else
               r["final"]["random_success"] for r in results if r["task"] == task]
    return sum(randoms) / len(randoms) if randoms else None


def report(spec: Spec, runs: list[Run], out=sys.stderr) -> dict:
    """Write table.md, table.json and the figure from the finished runs; returns the paths
    and the table."""
    spec.out.mkdir(parents=True, exist_ok=True)
    results = collect(runs)
    marks = mark_steps(spec, results)
    rows = table(results, runs, marks)
    md = markdown(spec, rows, marks)
    tmp = spec.out / ".table.md.tmp"
    tmp.write_text(md)
    tmp.replace(spec.out / "table.md")
    several = len(spec.ablations) > 1
    panels = []
    for task in spec.tasks:
        lines = []
        for row in rows:
            if row["task"] != task:
                continue
            curves = [r["rows"] for r in results if (r["task"], r["fusion"], r["ablation"])
                      == (task, row["fusion"], row["ablation"])]
            label = f"{row['fusion']} ({row['ablation']})" if several else row["fusion"]
            lines.append({"label": label, **mean_curve(curves)})
        panels.append({"title": task, "lines": lines,
                       "baseline": figure_baseline(results, task)})
    plot_bands(panels, spec.out / FIGURE,
               f"{spec.name}: eval success (mean ± std over seeds)")
    write_json(spec.out / "table.json", {
        "name": spec.name, "minutes": spec.minutes, "steps": spec.steps, "marks": marks,
        "preset": spec.preset,
        "final_eval_episodes": spec.final_eval_episodes, "rows": rows,
        "runs": [{k: r[k] for k in ("task", "fusion", "ablation", "seed", "run_dir")}
                 | {"final": r["final"]} for r in results],
        "curves": panels})
    print(md, file=out, flush=True)
    paths = {"table_md": str(spec.out / "table.md"), "table_json": str(spec.out / "table.json"),
             "figure": str(spec.out / FIGURE)}
    print(f"wrote {paths['table_md']}, {paths['table_json']}, {paths['figure']}", file=out,
          flush=True)
    return paths | {"rows": rows}

