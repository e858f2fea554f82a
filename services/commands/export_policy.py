"""`vtt export policy CHECKPOINT OUT`: the actor's encoder + policy head as a self-contained
`torch.export` program (OUT/policy.pt2) with its observation contract (OUT/policy.json), for a
robot computer with torch and without this repository (`vtt/export.py`)."""

from __future__ import annotations

import argparse
import json

from services.errors import UserError

COMMAND = ("export", "policy")
HELP = "export a checkpoint's actor (encoder + policy) as a torch.export program + contract"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="a checkpoint file, or a run folder (its best.pt when "
                                      "present, else latest.pt; see --which)")
    p.add_argument("out", help="folder for policy.pt2 and policy.json")
    p.add_argument("--which", choices=("best", "latest"), default=None,
                   help="for a run folder: the best-eval or the latest checkpoint")
    p.add_argument("--json", action="store_true", help="end with the contract as one JSON line")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from services.errors import writable_dir
    from vtt.export import CONTRACT, PROGRAM, export_policy
    from vtt.learning.checkpoint import resolve

    try:
        file = resolve(args.checkpoint, args.which)
        writable_dir(args.out, "OUT")
        contract = export_policy(file, args.out)
    except (FileNotFoundError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    out = Path(args.out)
    print(f"exported {contract['checkpoint']} ({contract['task']}, {contract['fusion']}, "
          f"learner step {contract['learner_step']}) to {out / PROGRAM} with its contract "
          f"{out / CONTRACT}", file=sys.stderr)
    if args.json:
        print(json.dumps(contract), flush=True)
    return 0
