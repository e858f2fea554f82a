"""Running an experiment's planned runs as `vtt local` child processes, a few at a time:
skipping finished runs, resuming checkpointed ones, stopping them all on SIGTERM/SIGINT."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.experiment.spec import Run, Spec, budget_text
from services.launch.children import Child, stop_in_order


class Interrupted(Exception):
    """The experiment was stopped by a signal; its running runs were stopped, unfinished."""

    def __init__(self, signum: int, stopped: list[str]):
        self.signum, self.stopped = signum, list(stopped)
        self.signame = name = signal.Signals(signum).name
        super().__init__(f"interrupted by {name}: stopped {len(stopped)} running run(s) "
                         f"({', '.join(stopped) or 'none'}), unfinished; a restart runs them again")



def _child_env(jobs: int) -> dict:
    """What a run's process gets over the runner's environment."""
    if jobs > 1:  # one torch/OpenMP thread per child: the children share the cores
        return {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return {}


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
    seen = signals.count if signals is not None else 0
    return stop_in_order([children], timeout_s,
                         kill_now=None if signals is None else lambda: signals.count > seen,
                         say=lambda text: print(text, file=out, flush=True))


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
    running: dict[str, tuple[Run, Child, float]] = {}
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
                    # a runner that dies (SIGKILL) stops its runs (the child's lifeline): a
                    # restarted one would resume them again while the orphans still ran
                    child = Child(run.name, "local", cmd, run.folder / "local.log",
                                  env=_child_env(jobs), watch=False)
                    child.start()
                    running[run.name] = (run, child, time.monotonic())
                    print(f"[{time.monotonic() - t0:7.0f}s] {'resume' if resume else 'start '} "
                          f"{run.name} (pid {child.pid}): vtt local {' '.join(argv)}", file=out,
                          flush=True)
                signals.event.wait(0.5)
                for name, (run, child, started) in list(running.items()):
                    rc = child.poll()
                    if rc is None or signals.event.is_set():  # a stopped child: see below
                        continue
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
                    for run, _, _ in running.values():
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
    codes = stop_children([(name, child.proc) for name, (_, child, _) in running.items()],
                          timeout_s, signals, out)
    stopped = []
    for name, (run, _, _) in running.items():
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


