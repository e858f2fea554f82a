"""`vtt experiment SPEC.toml`: a grid of `vtt local` runs at one budget (env steps or minutes), then its table and figure.

The spec (TOML; format in `services/experiment/__init__.py`, examples in `experiments/`) names tasks,
fusions, seeds, ablation variants and a budget. The runs go to `<out>/runs/`, `--jobs` at a
time (each child with one torch thread when jobs > 1); finished runs (with final_eval.json)
are skipped on a restart. Then `<out>/table.md`, `table.json` and `success_vs_steps.png`
are written from every finished run. `--report` only writes those; `--dry-run` lists the
commands. Exit status 1 if a run failed (the report covers the others).

SIGTERM or Ctrl-C stops it: every running child gets SIGTERM (it checkpoints and exits),
is waited for `--stop-timeout` seconds and then killed, and is left unfinished (an
`interrupted.json` in its folder) so that the next start runs it again; no report is written
and the exit status is 128 + the signal number (143 for SIGTERM, 130 for SIGINT).
"""

from __future__ import annotations

import argparse
import json

from services.errors import UserError

COMMAND = ("experiment",)
HELP = "run a TOML grid of vtt local runs (tasks x fusions x ablations x seeds); table + figure"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="the experiment spec, e.g. experiments/reach_vtt.toml")
    p.add_argument("--jobs", type=int, default=1,
                   help="runs at once (default 1; 0: one per CPU core); with more than one, "
                        "each run gets one torch thread")
    p.add_argument("--out", default=None, help="the experiment folder (default: the spec's out)")
    p.add_argument("--report", action="store_true",
                   help="run nothing: write the table and figure from the finished runs")
    p.add_argument("--dry-run", action="store_true", help="print the runs and their commands")
    p.add_argument("--status-every", type=float, default=60.0,
                   help="seconds between status lines of the running runs")
    p.add_argument("--stop-timeout", type=float, default=60.0,
                   help="on SIGTERM/Ctrl-C: seconds to wait for the running runs to "
                        "checkpoint and exit before they are killed (default 60)")
    p.add_argument("--json", action="store_true", help="end with a JSON line: runs and outputs")


def run(args: argparse.Namespace) -> int:
    import os
    import sys
    from pathlib import Path

    from services.experiment.grid import Interrupted, run_grid
    from services.experiment.report import report
    from services.experiment.spec import SpecError, load_spec, plan

    try:
        spec = load_spec(args.spec)
    except SpecError as exc:
        raise UserError(str(exc)) from exc
    if args.out:
        spec.out = Path(args.out)
    cores = os.cpu_count() or 1
    jobs = cores if args.jobs == 0 else args.jobs
    if jobs < 1:
        raise UserError(f"--jobs must be >= 0, got {args.jobs}")
    if not args.stop_timeout >= 0:
        raise UserError(f"--stop-timeout must be >= 0, got {args.stop_timeout}")
    if jobs > cores:
        print(f"note: --jobs {jobs} on {cores} cores: the runs will share them", file=sys.stderr)
    runs = plan(spec, jobs)
    if args.dry_run:
        for r in runs:
            state = ("finished, skipped" if r.finished else "unfinished, to resume"
                     if r.resumable else "interrupted, to run again"
                     if (r.folder / "interrupted.json").exists() else "to run")
            print(f"{r.name} ({state}): vtt local {' '.join(r.argv)}")
        return 0
    status = {"skipped": [r.name for r in runs if r.finished], "finished": [], "failed": []}
    if not args.report:
        try:
            status = run_grid(spec, runs, jobs=jobs, status_every_s=args.status_every,
                              stop_timeout_s=args.stop_timeout)
        except Interrupted as exc:
            print(f"vtt experiment: {exc}", file=sys.stderr, flush=True)
            return 128 + exc.signum
    paths = report(spec, runs)
    if args.json:
        print(json.dumps({"name": spec.name, "out": str(spec.out), **status,
                          **{k: v for k, v in paths.items() if k != "rows"},
                          "rows": paths["rows"]}), flush=True)
    if status["failed"]:
        print(f"vtt experiment: {len(status['failed'])} run(s) failed: "
              f"{', '.join(status['failed'])}", file=sys.stderr)
        return 1
    return 0
