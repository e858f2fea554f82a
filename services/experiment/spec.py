"""An experiment spec (TOML) checked and planned into runs: one `vtt local` command per grid
cell and seed (format: `services/experiment/__init__.py`)."""

from __future__ import annotations

import argparse
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from services.builder import agent_config, parse_overrides
from services.commands import local as local_command
from vtt.config import FUSIONS, PRESETS
from vtt.envs import TASKS

TOP_KEYS = {"name", "out", "description", "tasks", "fusions", "seeds", "preset", "budget",
            "ablations"}
BUDGET_KEYS = {"minutes", "steps", "marks", "final_eval_episodes", "args", "set"}
ABLATION_KEYS = {"contact_loss", "alignment_loss", "compression", "param_matched", "set",
                 "args"}
# `vtt local` options the runner sets itself, refused in budget.args and an ablation's args
RUNNER_OPTIONS = {"--task", "--fusion", "--seed", "--preset", "--minutes", "--steps",
                  "--final-eval-episodes", "--run-dir", "--runs", "--resume", "--json"}
THRESHOLDS = (0.5, 0.8)
DEFAULT_MARKS = 2000  # env steps between the table's success columns
FIGURE = "success_vs_steps.png"


class SpecError(ValueError):
    """A bad experiment spec; the message names the key."""




@dataclass
class Spec:
    name: str
    out: Path
    tasks: list[str]
    fusions: list[str]
    seeds: list[int]
    minutes: float | None = None  # a wall-clock budget (compares hosts as much as arms), or
    steps: int | None = None  # an env-step budget: every arm ends at the same env steps
    marks: int = DEFAULT_MARKS
    preset: str = "cpu"
    final_eval_episodes: int = 100
    args: list[str] = field(default_factory=list)
    sets: list[str] = field(default_factory=list)
    ablations: dict[str, dict] = field(default_factory=lambda: {"full": {}})
    description: str = ""
    path: Path | None = None


@dataclass
class Run:
    task: str
    fusion: str
    ablation: str
    seed: int
    folder: Path
    argv: list[str]  # the `vtt local` arguments, after `python -m services.cli local`

    @property
    def name(self) -> str:
        return self.folder.name

    @property
    def finished(self) -> bool:
        return (self.folder / "final_eval.json").exists()

    @property
    def resumable(self) -> bool:
        """Unfinished with a checkpoint: the next start continues it with `--resume`."""
        return not self.finished and (self.folder / "checkpoints" / "latest.pt").exists()


# ---------------------------------------------------------------------------------- the spec
def _type_name(value) -> str:
    return type(value).__name__


def _check_list(where: str, value, kind, allowed=None) -> list:
    if not isinstance(value, list) or not value:
        raise SpecError(f"{where} must be a non-empty list, got {value!r}")
    for item in value:
        if not isinstance(item, kind) or (kind is int and isinstance(item, bool)):
            raise SpecError(f"{where} must hold {kind.__name__}s, got {item!r} "
                            f"({_type_name(item)})")
        if allowed is not None and item not in allowed:
            raise SpecError(f"{where}: unknown value {item!r}; choose from {sorted(allowed)}")
    if len(set(value)) != len(value):
        raise SpecError(f"{where} repeats a value: {value!r}")
    return list(value)


def _check_keys(where: str, table: dict, known: set) -> None:
    unknown = sorted(set(table) - known)
    if unknown:
        raise SpecError(f"unknown key{'s' if len(unknown) > 1 else ''} "
                        f"{', '.join(repr(f'{where}{k}') for k in unknown)}; "
                        f"known: {', '.join(sorted(known))}")


def _check_sets(where: str, value) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SpecError(f"{where} must be a list of 'section.field=value' strings, got {value!r}")
    for v in value:
        key, sep, _ = v.partition("=")
        if not sep or not key:
            raise SpecError(f"{where}: {v!r} must look like section.field=value")
    return list(value)


def _number(where: str, value, minimum: float, integer: bool = False):
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds):
        raise SpecError(f"{where} must be {'an integer' if integer else 'a number'}, "
                        f"got {value!r} ({_type_name(value)})")
    if not value >= minimum:
        raise SpecError(f"{where} must be >= {minimum}, got {value!r}")
    return value


def parse_spec(data: dict, path: Path | None = None) -> Spec:
    """Validate a spec's TOML tables; SpecError names the first bad key."""
    _check_keys("", data, TOP_KEYS)
    for key in ("tasks", "fusions", "seeds", "budget"):
        if key not in data:
            raise SpecError(f"missing key {key!r}")
    name = data.get("name", path.stem if path is not None else None)
    if not isinstance(name, str) or not name or "/" in name:
        raise SpecError(f"name must be a non-empty string without '/', got {name!r}")
    out = data.get("out", f"runs/experiments/{name}")
    if not isinstance(out, str) or not out:
        raise SpecError(f"out must be a path string, got {out!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise SpecError(f"description must be a string, got {description!r}")
    preset = data.get("preset", "cpu")
    if preset not in PRESETS:
        raise SpecError(f"preset: unknown value {preset!r}; choose from {sorted(PRESETS)}")
    tasks = _check_list("tasks", data["tasks"], str, set(TASKS))
    fusions = _check_list("fusions", data["fusions"], str, set(FUSIONS))
    seeds = _check_list("seeds", data["seeds"], int)

    budget = data["budget"]
    if not isinstance(budget, dict):
        raise SpecError(f"budget must be a table ([budget]), got {budget!r}")
    _check_keys("budget.", budget, BUDGET_KEYS)
    if ("minutes" in budget) == ("steps" in budget):
        raise SpecError("budget needs exactly one of 'budget.steps' (env steps: every arm ends "
                        "at the same env steps, the comparison to make) and 'budget.minutes' "
                        "(wall clock: compares hosts as much as arms)")
    minutes = (float(_number("budget.minutes", budget["minutes"], 1e-3))
               if "minutes" in budget else None)
    steps = int(_number("budget.steps", budget["steps"], 100, integer=True)) \
        if "steps" in budget else None
    marks = int(_number("budget.marks", budget.get("marks", DEFAULT_MARKS), 1, integer=True))
    episodes = _number("budget.final_eval_episodes", budget.get("final_eval_episodes", 100), 1,
                       integer=True)
    args = _check_args("budget", budget.get("args", []))
    sets = _check_sets("budget.set", budget.get("set", []))

    ablations = data.get("ablations", {"full": {}})
    if not isinstance(ablations, dict) or not ablations:
        raise SpecError(f"ablations must be a table of named variants, got {ablations!r}")
    checked = {}
    for label, switches in ablations.items():
        where = f"ablations.{label}"
        if not label.replace("_", "").replace("-", "").isalnum():
            raise SpecError(f"{where}: a variant name may hold letters, digits, - and _ only")
        if not isinstance(switches, dict):
            raise SpecError(f"{where} must be a table of switches, got {switches!r}")
        _check_keys(f"{where}.", switches, ABLATION_KEYS)
        for key in ("contact_loss", "alignment_loss", "param_matched"):
            if key in switches and not isinstance(switches[key], bool):
                raise SpecError(f"{where}.{key} must be true or false, got {switches[key]!r}")
        if "compression" in switches:
            _number(f"{where}.compression", switches["compression"], 1, integer=True)
        if "set" in switches:
            _check_sets(f"{where}.set", switches["set"])
        if "args" in switches:
            _check_args(where, switches["args"])
        checked[label] = dict(switches)
    spec = Spec(name=name, out=Path(out), tasks=tasks, fusions=fusions, seeds=seeds,
                minutes=minutes, steps=steps, marks=marks, preset=preset, final_eval_episodes=int(episodes),
                args=list(args), sets=sets, ablations=checked, description=description,
                path=path)
    _check_local_args(spec)
    return spec


def load_spec(path: str | Path) -> Spec:
    """Read and validate a spec file; SpecError names a bad key or a TOML syntax error."""
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"no spec file at {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from exc
    try:
        return parse_spec(data, path)
    except SpecError as exc:
        raise SpecError(f"{path}: {exc}") from exc


def _check_args(where: str, args) -> list[str]:
    """`vtt local` flags of budget.args or of an ablation: strings, none the runner sets."""
    if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
        raise SpecError(f"{where}.args must be a list of strings, got {args!r}")
    for a in args:
        if a.split("=", 1)[0] in RUNNER_OPTIONS:
            raise SpecError(f"{where}.args: {a.split('=', 1)[0]} is set by the runner from "
                            f"the spec (tasks, fusions, seeds, preset, budget.steps or "
                            f"budget.minutes, budget.final_eval_episodes); remove it")
        if a in ("--set",):
            raise SpecError(f"{where}.args: put overrides in {where}.set, not --set")
    return list(args)


class _RaisingParser(argparse.ArgumentParser):
    where = "budget.args"

    def error(self, message: str):
        raise SpecError(f"{self.where}: vtt local refuses them: {message}")


def _check_local_args(spec: Spec) -> None:
    """Parse budget.args, and them with each ablation's args, with `vtt local`'s own parser,
    so that a typo fails now."""
    parser = _RaisingParser(prog="vtt local", add_help=False, allow_abbrev=False)
    local_command.add_arguments(parser)
    parser.parse_args(list(spec.args))
    for label, switches in spec.ablations.items():
        if switches.get("args"):
            parser.where = f"ablations.{label}.args"
            parser.parse_args(list(spec.args) + list(switches["args"]))


# --------------------------------------------------------------------------------- the grid
def ablation_sets(spec: Spec, fusion: str, task: str, switches: dict) -> list[str]:
    """The `--set` overrides of one run: budget.set, then the ablation's switches."""
    sets = list(spec.sets)
    if switches.get("contact_loss") is False:
        sets.append("contact_loss=false")
    if switches.get("alignment_loss") is False:
        sets.append("alignment_loss=false")
    if "compression" in switches:
        sets.append(f"fusion.compression={int(switches['compression'])}")
    sets += list(switches.get("set", []))
    if switches.get("param_matched") and fusion in ("concat", "poe"):
        sets.append(f"fusion.cnn_channels={matched_width(spec.preset, fusion, task, sets)}")
    return sets


def matched_width(preset: str, fusion: str, task: str, sets: list[str]) -> int:
    """The CNN width of `fusion` whose encoder is closest in parameters to the VTT's under the
    same preset and overrides."""
    from vtt.models import match_parameters  # torch: seconds of the runner's start-up, only here

    over = parse_overrides(sets)
    vtt_cfg = agent_config(preset, "vtt", task, device="cpu", overrides=over).fusion
    cfg = agent_config(preset, fusion, task, device="cpu", overrides=over).fusion
    return int(match_parameters(cfg, vtt_cfg).cnn_channels)


def plan(spec: Spec, jobs: int = 1) -> list[Run]:
    """Every run of the grid, in order task, seed, ablation, fusion: with `jobs` > 1 the runs
    side by side are the fusions (then the ablations) of one seed, which share the machine's
    load and, across resumed segments, its sessions, so they compare."""
    runs = []
    for task in spec.tasks:
        for seed in spec.seeds:
            for label, switches in spec.ablations.items():
                for fusion in spec.fusions:
                    sets = ablation_sets(spec, fusion, task, switches)
                    folder = spec.out / "runs" / f"{task}-{fusion}-{label}-s{seed}"
                    argv = ["--task", task, "--fusion", fusion, "--preset", spec.preset,
                            "--seed", str(seed), *budget_argv(spec),
                            "--final-eval-episodes", str(spec.final_eval_episodes),
                            "--run-dir", str(folder)]
                    if "--metrics-port" not in spec.args:
                        argv += ["--metrics-port", "-1"]
                    if jobs > 1 and "--threads" not in spec.args:
                        argv += ["--threads", "1"]
                    argv += list(spec.args) + list(switches.get("args", []))
                    for s in sets:
                        argv += ["--set", s]
                    runs.append(Run(task, fusion, label, seed, folder, argv))
    return runs


def budget_argv(spec: Spec) -> list[str]:
    """The `vtt local` budget flags of every run of the spec."""
    if spec.steps is not None:
        return ["--steps", str(spec.steps)]
    return ["--minutes", f"{spec.minutes:g}"]


def budget_text(spec: Spec) -> str:
    if spec.steps is not None:
        return f"{spec.steps:,} env steps"
    return f"{spec.minutes:g} min"

