"""`vtt demos record`: record demonstration episodes of a sim task into a folder.

The episodes go through the actors' env loop and chunker and are stored as the replay's own
segment format of StepChunk messages, with a manifest (task, env options, seeds, success per
episode): `services/data/demos.py` documents the format.
"""

from __future__ import annotations

import argparse

from services.builder import positive_int
from services.errors import UserError

COMMAND = ("demos", "record")
HELP = "record demonstration episodes (scripted controller or random) into a folder"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from services.builder import CHUNK_STEPS
    from vtt.envs import TASKS, add_env_set_argument

    p.add_argument("--task", required=True, choices=tuple(TASKS))
    p.add_argument("--episodes", type=positive_int, default=20)
    p.add_argument("--out", required=True, help="a new folder for the set")
    p.add_argument("--policy", default="scripted", choices=("scripted", "random"),
                   help="the task's scripted controller (expert_action), or uniform random")
    p.add_argument("--seed", type=int, default=0, help="episode k is reset with seed + k")
    p.add_argument("--chunk-steps", type=positive_int, default=CHUNK_STEPS,
                   help="steps per stored chunk (the actors')")
    p.add_argument("--json", action="store_true", help="print the manifest's summary as JSON")
    add_env_set_argument(p)


def run(args: argparse.Namespace) -> int:
    from services.data.demos import DemoError, record_demos, report_recording
    from vtt.envs import parse_env_sets

    try:
        overrides = parse_env_sets(args.task, args.env_sets)
        manifest = record_demos(args.task, args.episodes, args.out, policy=args.policy,
                                seed=args.seed, env_overrides=overrides,
                                chunk_steps=args.chunk_steps)
    except (DemoError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    report_recording(manifest, args.out, args.json)
    return 0
