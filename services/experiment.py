"""Experiment grids: tasks x fusions x ablations x seeds as `vtt local` processes at one budget.

    spec = load_spec("experiments/reach_vtt.toml")       # SpecError names a bad key
    runs = plan(spec)                                    # one Run per grid cell and seed
    run_grid(spec, runs, jobs=1)                         # skips finished runs
    report(spec, runs)                                   # table.md, table.json, figure

A spec is a TOML file (read with `tomllib`):

    name = "pushing_vtt_concat"        # optional: the file's stem
    out = "runs/experiments/pushing"   # optional: runs/experiments/<name> (from the cwd)
    description = "free text"          # optional
    tasks = ["pushing"]
    fusions = ["vtt", "concat"]
    seeds = [0, 1]
    preset = "cpu"                     # optional: cpu

    [budget]
    steps = 6000                       # the env-step budget of every run (`--steps`), or
    # minutes = 150                    # a wall-clock budget (`--minutes`): one of the two
    marks = 2000                       # optional: 2000, the table's env-step columns
    final_eval_episodes = 100          # optional: 100 (`--final-eval-episodes`)
    args = ["--min-steps", "1000"]     # optional: more `vtt local` arguments for every run
    set = ["sac.batch_size=64"]        # optional: `--set` overrides for every run

    [ablations.no_contact]             # optional: one variant "full" with no switch
    contact_loss = false

Ablation switches, each mapped onto the agent config through `vtt local --set`:
`contact_loss = false` -> `contact_loss=false` (no BCE on the contact token);
`alignment_loss = false` -> `alignment_loss=false` (no alignment token loss, no misaligned
step); `compression = N` -> `fusion.compression=N` (VTT's per-token compression d -> d/N;
1 = none); `param_matched = true` -> `fusion.cnn_channels=<width>`, the concat / PoE CNN
width whose encoder parameter count is closest to the VTT's at the same preset and overrides
(`vtt.models.match_parameters`; a no-op for vtt and mult); `set = [...]` -> more overrides.

Every run is a folder `<out>/runs/<task>-<fusion>-<ablation>-s<seed>/` (the `vtt local`
run folder, with its `local.log`, the `command.json` that launched it, its TensorBoard events
and videos/: `tensorboard --logdir <out>` shows the arms and seeds side by side). A run is finished
when its `final_eval.json` exists; a restart skips finished runs and resumes unfinished ones
that hold a checkpoint (`vtt local --resume`: the learner from its checkpoint, the replay
from its saved chunks, the wall-clock budget counting the earlier segments; a run whose
spec changed since is refused by `vtt local` and fails, naming the fields: delete its folder
to start it afresh); an unfinished run without a checkpoint starts afresh (its partial
folder is replaced). SIGTERM or SIGINT (Ctrl-C) stops the experiment:
the runner sends SIGTERM to every running child, waits `stop_timeout_s` (then SIGKILL; a
second signal kills at once), writes `interrupted.json` into each stopped run's folder (and
moves away a final_eval.json of a child that did not exit cleanly), so a restart runs them
again, and raises `Interrupted` (`vtt experiment` exits 128 + the signal number). Results, in `<out>/`: `table.md` and `table.json`
(per task x fusion x ablation: final success mean and std over seeds, the std with ddof=1, 0
for one seed; final return; the random policy on the same held-out episodes; env steps to
50% and 80% eval success, the first periodic evaluation of each seed at or above the
threshold, averaged over the seeds that got there, with how many did) and
`success_vs_steps.png` (the paper's figure: periodic eval success against env steps, mean and
a +-1 std band over seeds per fusion, one panel per task; the dashed line is the random
policy on the same periodic episodes, each run's `baseline.json`, averaged).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.builder import agent_config, parse_overrides
from services.commands import local as local_command
from services.launch.lifeline import supervised_env
from vtt.config import FUSIONS, PRESETS
from vtt.envs import TASKS
from vtt.learning.checkpoint import write_json
from vtt.learning.curves import CurveLog, plot_bands

TOP_KEYS = {"name", "out", "description", "tasks", "fusions", "seeds", "preset", "budget",
            "ablations"}
BUDGET_KEYS = {"minutes", "steps", "marks", "final_eval_episodes", "args", "set"}
ABLATION_KEYS = {"contact_loss", "alignment_loss", "compression", "param_matched", "set"}
# `vtt local` options the runner sets itself, refused in budget.args
RUNNER_OPTIONS = {"--task", "--fusion", "--seed", "--preset", "--minutes", "--steps",
                  "--final-eval-episodes", "--run-dir", "--runs", "--resume", "--json"}
THRESHOLDS = (0.5, 0.8)
DEFAULT_MARKS = 2000  # env steps between the table's success columns
FIGURE = "success_vs_steps.png"


class SpecError(ValueError):
    """A bad experiment spec; the message names the key."""


class Interrupted(Exception):
    """The experiment was stopped by a signal; its running runs were stopped, unfinished."""

    def __init__(self, signum: int, stopped: list[str]):
        self.signum, self.stopped = signum, list(stopped)
        self.signame = name = signal.Signals(signum).name
        super().__init__(f"interrupted by {name}: stopped {len(stopped)} running run(s) "
                         f"({', '.join(stopped) or 'none'}), unfinished; a restart runs them again")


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
    args = budget.get("args", [])
    if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
        raise SpecError(f"budget.args must be a list of strings, got {args!r}")
    for a in args:
        if a.split("=", 1)[0] in RUNNER_OPTIONS:
            raise SpecError(f"budget.args: {a.split('=', 1)[0]} is set by the runner from the "
                            f"spec (tasks, fusions, seeds, preset, budget.steps or "
                            f"budget.minutes, budget.final_eval_episodes); remove it")
        if a in ("--set",):
            raise SpecError("budget.args: put overrides in budget.set, not --set")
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


class _RaisingParser(argparse.ArgumentParser):
    def error(self, message: str):
        raise SpecError(f"budget.args: vtt local refuses them: {message}")


def _check_local_args(spec: Spec) -> None:
    """Parse budget.args with `vtt local`'s own parser, so that a typo fails now."""
    parser = _RaisingParser(prog="vtt local", add_help=False, allow_abbrev=False)
    local_command.add_arguments(parser)
    parser.parse_args(list(spec.args))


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
                    argv += list(spec.args)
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


def _child_env(jobs: int) -> dict:
    # a runner that dies (SIGKILL) stops its runs: a restarted one would resume them again
    # while the orphans still ran (services.launch.lifeline)
    env = supervised_env()
    if jobs > 1:  # one torch/OpenMP thread per child: the children share the cores
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def _last_line(path: Path) -> str:
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else ""
    except OSError:
        return ""


class _StopSignals:
    """While active, SIGTERM and SIGINT set `signum` and `event` instead of killing the
    process or raising KeyboardInterrupt at an arbitrary line (which could land between a
    child's start and its bookkeeping); the previous handlers come back on exit. Outside
    the main thread (where handlers cannot be set) it does nothing."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.event = threading.Event()
        self.signum: int | None = None
        self.count = 0
        self._previous: dict = {}

    def _handle(self, signum, _frame) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum
        self.event.set()

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def stop_children(children: list[tuple[str, subprocess.Popen]], timeout_s: float,
                  signals: _StopSignals | None = None, out=sys.stderr) -> dict[str, int]:
    """SIGTERM every child, wait up to `timeout_s` in all for them to exit, then SIGKILL the
    rest (at once on a further signal counted by `signals`); returns {name: exit status}."""
    for _, proc in children:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    seen = signals.count if signals is not None else 0
    deadline = time.monotonic() + timeout_s
    while any(proc.poll() is None for _, proc in children):
        again = signals is not None and signals.count > seen
        if again or time.monotonic() >= deadline:
            for name, proc in children:
                if proc.poll() is None:
                    print(f"killing {name} (pid {proc.pid}): "
                          f"{'a second signal' if again else f'not stopped after {timeout_s:g}s'}",
                          file=out, flush=True)
                    proc.kill()
            for _, proc in children:
                proc.wait()
            break
        time.sleep(0.05)
    return {name: proc.returncode for name, proc in children}


def _mark_interrupted(run: Run, rc: int, reason: str) -> bool:
    """After a stop: whether the run finished anyway (exit 0 with its final_eval.json); if
    not, it is left unfinished with an `interrupted.json`, for the next start to re-run."""
    if rc == 0 and run.finished:
        return True
    final = run.folder / "final_eval.json"
    if final.exists():  # killed after writing it: the run did not end cleanly
        final.replace(run.folder / "final_eval.json.interrupted")
    (run.folder / "interrupted.json").write_text(json.dumps(
        {"reason": reason, "exit_status": rc, "at": time.time()}, indent=1))
    return False


def run_grid(spec: Spec, runs: list[Run], jobs: int = 1, out=sys.stderr,
             python: str = sys.executable, status_every_s: float = 60.0,
             stop_timeout_s: float = 60.0) -> dict:
    """Run the unfinished runs as `vtt local` processes, `jobs` at a time; returns
    {"skipped", "finished", "failed"} run names. SIGTERM or SIGINT stops the children
    (SIGTERM: they checkpoint and exit; SIGKILL after `stop_timeout_s`; they stay unfinished)
    and raises `Interrupted`; any other exception stops them the same way and propagates."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    spec.out.mkdir(parents=True, exist_ok=True)
    copy = spec.out / "spec.toml"
    if spec.path is not None and not (copy.exists() and copy.samefile(spec.path)):
        shutil.copyfile(spec.path, copy)
    result: dict[str, list[str]] = {"skipped": [], "finished": [], "failed": []}
    pending = []
    for run in runs:
        if run.finished:
            result["skipped"].append(run.name)
            _warn_if_changed(run, out)
        else:
            pending.append(run)
    print(f"experiment {spec.name}: {len(runs)} runs, {len(result['skipped'])} finished "
          f"(skipped), {len(pending)} to run, {jobs} at a time, {budget_text(spec)} each "
          f"-> {spec.out}", file=out, flush=True)
    running: dict[str, tuple[Run, subprocess.Popen, object, float]] = {}
    t0 = time.monotonic()
    last_status = t0
    done = 0
    total = len(pending)
    with _StopSignals() as signals:
        try:
            while (pending or running) and not signals.event.is_set():
                while pending and len(running) < jobs and not signals.event.is_set():
                    run = pending.pop(0)
                    resume = run.resumable
                    if resume:
                        (run.folder / "interrupted.json").unlink(missing_ok=True)
                    else:
                        if run.folder.exists():  # no checkpoint to continue: afresh
                            shutil.rmtree(run.folder)
                        run.folder.mkdir(parents=True)
                    argv = [*run.argv, "--resume"] if resume else run.argv
                    cmd = [python, "-m", "services.cli", "local", *argv]
                    (run.folder / "command.json").write_text(json.dumps(
                        {"argv": ["vtt", "local", *run.argv], "task": run.task,
                         "fusion": run.fusion, "ablation": run.ablation, "seed": run.seed},
                        indent=1))
                    log = (run.folder / "local.log").open("a" if resume else "w")
                    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                            env=_child_env(jobs))
                    running[run.name] = (run, proc, log, time.monotonic())
                    print(f"[{time.monotonic() - t0:7.0f}s] {'resume' if resume else 'start '} "
                          f"{run.name} (pid {proc.pid}): vtt local {' '.join(argv)}", file=out,
                          flush=True)
                signals.event.wait(0.5)
                for name, (run, proc, log, started) in list(running.items()):
                    rc = proc.poll()
                    if rc is None or signals.event.is_set():  # a stopped child: see below
                        continue
                    log.close()
                    del running[name]
                    done += 1
                    took = time.monotonic() - started
                    if rc == 0 and run.finished:
                        final = json.loads((run.folder / "final_eval.json").read_text())
                        result["finished"].append(name)
                        print(f"[{time.monotonic() - t0:7.0f}s] done   {name} ({done}/{total}) "
                              f"in {took:.0f}s: success {final['final_eval_success']:.2f} "
                              f"(random {final['random_success']:.2f}), env_steps "
                              f"{final['env_steps']}", file=out, flush=True)
                    else:
                        result["failed"].append(name)
                        tail = (run.folder / "local.log").read_text(errors="replace")
                        tail = "\n".join(tail.strip().splitlines()[-15:])
                        print(f"[{time.monotonic() - t0:7.0f}s] FAILED {name} ({done}/{total}): "
                              f"exit {rc}, {'no final_eval.json' if rc == 0 else 'see'} "
                              f"{run.folder / 'local.log'}; its tail:\n{tail}", file=out,
                              flush=True)
                if running and time.monotonic() - last_status >= status_every_s:
                    last_status = time.monotonic()
                    for run, _, _, _ in running.values():
                        print(f"[{last_status - t0:7.0f}s] {run.name}: "
                              f"{_last_line(run.folder / 'local.log')}", file=out, flush=True)
        except BaseException as exc:
            _stop_running(running, stop_timeout_s, signals, type(exc).__name__, out)
            raise
        if signals.event.is_set():
            name = signal.Signals(signals.signum).name
            print(f"{name}: stopping {len(running)} running run(s): "
                  f"{', '.join(running) or 'none'}", file=out, flush=True)
            stopped = _stop_running(running, stop_timeout_s, signals, name, out)
            raise Interrupted(signals.signum, stopped)
    return result


def _stop_running(running: dict, timeout_s: float, signals: _StopSignals, reason: str,
                  out) -> list[str]:
    """Stop the running children; returns the names of those left unfinished."""
    codes = stop_children([(name, proc) for name, (_, proc, _, _) in running.items()],
                          timeout_s, signals, out)
    stopped = []
    for name, (run, _, log, _) in running.items():
        log.close()
        if _mark_interrupted(run, codes[name], reason):
            print(f"{name} finished before it stopped (exit 0, final_eval.json)", file=out,
                  flush=True)
        else:
            stopped.append(name)
            print(f"stopped {name} (exit {codes[name]}; unfinished, a restart runs it again)",
                  file=out, flush=True)
    running.clear()
    return stopped


def _warn_if_changed(run: Run, out) -> None:
    path = run.folder / "command.json"
    if not path.exists():
        return
    before = json.loads(path.read_text()).get("argv")
    if before != ["vtt", "local", *run.argv]:
        print(f"note: {run.name} finished under another command ({' '.join(before or [])}); "
              f"kept as it is (delete its folder to run it again)", file=out, flush=True)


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
