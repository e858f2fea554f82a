"""`vtt dataset export SRC OUT --format lerobot`: a demonstration set or a run's replay as a
LeRobot dataset (`services/data/export.py`; the format: `services/data/lerobot.py`)."""

from __future__ import annotations

import argparse
import json

from services.builder import positive_int
from services.errors import UserError

COMMAND = ("dataset", "export")
HELP = "write a demonstration set or a run's replay as a LeRobot (v2.1) dataset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", help="a demonstration set (vtt demos record), a run folder, or its "
                               "replay/ segment log")
    p.add_argument("out", help="a new folder for the dataset")
    p.add_argument("--format", dest="fmt", choices=("lerobot",), default="lerobot")
    p.add_argument("--task", default=None, help="export this task's episodes (a replay of "
                                                "several tasks)")
    p.add_argument("--fps", type=positive_int, default=None,
                   help="the dataset's fps (default: the env's render_fps, 20)")
    p.add_argument("--json", action="store_true", help="end with the summary as one JSON line")


def run(args: argparse.Namespace) -> int:
    import sys

    from services.data.demos import DemoError
    from services.data.export import export

    try:
        summary = export(args.src, args.out, args.fmt, args.task, args.fps)
    except (DemoError, OSError) as exc:
        raise UserError(str(exc)) from exc
    print(f"exported {summary['episodes']} {summary['task']} episodes ({summary['frames']} "
          f"frames, {summary['fps']} fps) of {summary['kind']} {args.src} to {args.out} in "
          f"{summary['seconds']:.1f}s" + (f"; skipped {summary['skipped']} partial episodes"
                                          if summary["skipped"] else ""),
          file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0
