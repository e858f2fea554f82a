"""The walk of a run's config from `vtt local`'s command line to the first env it makes:
which of the project's modules the calls pass through, and how often they come back to one
they had left (issue 33's measure of how far a knob travels).

    python bench/config_walk.py [--json] [-- vtt local flags]

Runs `vtt local` in this process (in-process envs, tiny preset, a throwaway run folder) with
a profile hook on the main thread; the walk starts at the call of `run_local` (the command
line parsed and turned into the run's config) and ends at the first call of
`vtt.envs.make`, where the process stops. Only calls into the project's own
modules (services/, vtt/, proto/) count, and none made while a module is being imported;
the modules of vtt/models/ count as one, `vtt.models` (building the networks, where no knob
of the run travels: its back and forth between layers.py and latent.py would swamp the rest).
It prints the modules in the order the walk entered them, each entry a step, and the
figures: modules (distinct), steps (entries into a module) and returns (entries into a
module the walk had already left). Point PYTHONPATH at another checkout to walk that one:
the script reaches the project only through `services.cli`.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

PARTS = ("services", "vtt", "proto")


def module_of(filename: str, roots: list[Path]) -> str | None:
    """The dotted module name of a file of the project, None for any other file."""
    path = Path(filename)
    for root in roots:
        try:
            rel = path.relative_to(root)
        except ValueError:
            continue
        if rel.parts and rel.parts[0] in PARTS and rel.suffix == ".py":
            name = ".".join(rel.with_suffix("").parts)
            if name.startswith("vtt.models."):
                return "vtt.models"
            return name[: -len(".__init__")] if name.endswith(".__init__") else name
    return None


def figures(steps: list[str]) -> dict:
    """Modules, steps and returns of a walk given as the modules it entered, in order."""
    left: set[str] = set()
    returns = 0
    for prev, cur in zip(steps, steps[1:], strict=False):
        left.add(prev)
        if cur in left:
            returns += 1
    return {"modules": len(set(steps)), "steps": len(steps), "returns": returns}


def main(argv: list[str]) -> int:
    as_json = "--json" in argv
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    roots = sorted({Path(p).resolve() for p in sys.path if p and Path(p).is_dir()}
                   | {Path.cwd().resolve()})
    run_dir = tempfile.mkdtemp(prefix="config-walk-")
    flags = ["local", "--task", "reach", "--preset", "tiny", "--steps", "200",
             "--no-env-workers", "--metrics-port", "-1", "--run-dir", run_dir, *extra]
    steps: list[str] = []
    importing = [0]
    started = [False]
    cache: dict[str, str | None] = {}

    def report() -> None:
        out = figures(steps) | {"walk": steps, "argv": ["vtt", *flags]}
        if as_json:
            print(json.dumps(out), flush=True)
        else:
            print(" -> ".join(steps))
            print(f"modules {out['modules']}, steps {out['steps']}, returns {out['returns']}",
                  flush=True)

    def hook(frame, event, _arg) -> None:
        code = frame.f_code
        if event not in ("call", "return"):
            return
        if code.co_name == "<module>":  # module-level code runs on import
            importing[0] += 1 if event == "call" else -1
            return
        if event != "call" or importing[0] > 0:
            return
        if not started[0]:
            if code.co_name != "run_local":
                return
            started[0] = True
        name = cache.get(code.co_filename, "")
        if name == "":
            name = cache[code.co_filename] = module_of(code.co_filename, roots)
        if name is None:
            return
        if not steps or steps[-1] != name:
            steps.append(name)
        if name == "vtt.envs" and code.co_name == "make":
            sys.setprofile(None)
            report()
            os._exit(0)

    from services import cli  # the checkout PYTHONPATH names

    sys.setprofile(hook)
    try:
        cli.main(flags)
    finally:
        sys.setprofile(None)
    print("the run ended without making an env", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
