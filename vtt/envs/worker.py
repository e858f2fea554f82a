"""A sim env in a worker process of its own, behind the same reset/step/close API.

    env = ProcessEnv("reach", seed=0, move_tolerance=1e-4)
    obs, info = env.reset()
    env.step_async(action); obs, reward, terminated, truncated, info = env.step_wait()
    env.close()

Why: PyBullet holds the GIL through every call (stepSimulation, getCameraImage, IK), so an
env stepped in one thread of a process stalls the Python of every other thread: measured on
this machine, a thread stepping a Panda scene cuts a second thread's small-tensor dispatch
rate about 9x. In `vtt local` the learner and the actor's env loop share one process, and
the learner's update is mostly small ops dispatched from Python. In a worker process the
physics runs on its own core and the parent waits on a pipe with the GIL released.

`start_envs(task, seeds)` starts several at once; `step_all(envs, actions)` steps a list of
envs at once: the process envs' steps run in
parallel, in-process envs (the real robot, tests) one after another.

Each worker runs in a session of its own, so the terminal's signals (Ctrl-C) reach only the
parent, which stops and closes its envs; the worker is never interrupted in a step.

The worker is a fresh interpreter (`python -m vtt.envs.worker`, never a fork: the parent
holds Zenoh and torch threads; and not multiprocessing's spawn, which re-imports the
parent's main script) talking pickled messages over two pipes. It exits when the parent closes the pipe or dies (its `recv` ends), so no
worker outlives its parent; a worker that dies raises `EnvWorkerError` in the parent with
its exit code. An exception inside the env is re-raised in the parent with the worker's
traceback in the message, and the worker stays usable.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import traceback
from multiprocessing.connection import Connection
from typing import Any

START_TIMEOUT_S = 120.0  # spawn + imports + scene build, on a loaded 2-core machine


class EnvWorkerError(RuntimeError):
    """The env's worker process died or did not start."""


def _serve(conn) -> None:
    """The worker's loop: build the env, then answer (command, argument) messages."""
    try:
        task, seed, overrides = conn.recv()
        from vtt import envs

        env = envs.make(task, seed=seed, **overrides)
        conn.send(("ok", {"action_space": env.action_space,
                          "observation_space": env.observation_space,
                          "max_episode_steps": env.max_episode_steps,
                          "task": env.task, "action_dim": env.action_dim}))
    except BaseException:
        conn.send(("error", traceback.format_exc()))
        return
    try:
        while True:
            try:
                cmd, arg = conn.recv()
            except (EOFError, OSError):  # the parent closed the pipe or died
                return
            if cmd == "close":
                conn.send(("ok", None))
                return
            try:
                if cmd == "step":
                    out = env.step(arg)
                elif cmd == "reset":
                    out = env.reset(**arg)
                else:
                    raise ValueError(f"unknown env worker command {cmd!r}")
                conn.send(("ok", out))
            except Exception:
                conn.send(("error", traceback.format_exc()))
    finally:
        env.close()


def _stderr_fd() -> int:
    """The parent's stderr for the worker's prints: fd 2 when sys.stderr is no file
    (pytest's capsys, an io.StringIO)."""
    try:
        return sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
        return 2


def spawn_worker(module: str, env: dict[str, str] | None = None):
    """`python -m <module> R W` in a fresh interpreter, talking over two pipes (R: what it
    reads, W: what it writes); its stdout goes to this process's stderr. Returns (the process,
    the Connection that sends to it, the one that receives from it). `env`: its environment
    (default this one's). It runs in a session of its own: a terminal's signals (Ctrl-C)
    reach only this process, which closes it."""
    to_child_r, to_child_w = os.pipe()
    from_child_r, from_child_w = os.pipe()
    try:
        # stdout=stderr: pybullet prints on import and connect; the parent's stdout
        # (a JSON line, for some commands) stays clean
        proc = subprocess.Popen(
            [sys.executable, "-m", module, str(to_child_r), str(from_child_w)],
            pass_fds=(to_child_r, from_child_w), stdin=subprocess.DEVNULL,
            stdout=_stderr_fd(), close_fds=True, env=env, start_new_session=True)
    except BaseException:
        os.close(to_child_w)
        os.close(from_child_r)
        raise
    finally:
        os.close(to_child_r)
        os.close(from_child_w)
    return proc, Connection(to_child_w, readable=False), Connection(from_child_r, writable=False)


class ProcessEnv:
    """Task `task` (as `vtt.envs.make(task, seed, **overrides)`) in a worker process."""

    def __init__(self, task: str, seed: int | None = None, **overrides: Any):
        from vtt.envs import TASKS

        if task not in TASKS:
            raise ValueError(f"unknown task {task!r}; known tasks: {sorted(TASKS)}")
        self._proc, self._send, self._conn = spawn_worker("vtt.envs.worker")
        self._pending = False
        self._closed = False
        self._send.send((task, seed, overrides))
        if not self._conn.poll(START_TIMEOUT_S):
            self._kill()
            raise EnvWorkerError(f"the {task} env worker did not start in {START_TIMEOUT_S:.0f} s")
        spec = self._answer()
        self.action_space = spec["action_space"]
        self.observation_space = spec["observation_space"]
        self.max_episode_steps = spec["max_episode_steps"]
        self.task = spec["task"]
        self.action_dim = spec["action_dim"]

    @property
    def pid(self) -> int:
        return self._proc.pid

    def _exitcode(self) -> int | None:
        try:
            return self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            return None

    def _answer(self):
        try:
            status, value = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise EnvWorkerError(f"the env worker (pid {self._proc.pid}) died, exit code "
                                 f"{self._exitcode()}") from exc
        if status == "error":
            raise RuntimeError(f"in the env worker (pid {self._proc.pid}):\n{value}")
        return value

    def _request(self, cmd: str, arg) -> None:
        if self._closed:
            raise RuntimeError("the env is closed")
        if self._pending:
            raise RuntimeError("a step is in flight: call step_wait() first")
        try:
            self._send.send((cmd, arg))
        except (BrokenPipeError, OSError) as exc:
            raise EnvWorkerError(f"the env worker (pid {self._proc.pid}) is gone, exit code "
                                 f"{self._exitcode()}") from exc

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._request("reset", {"seed": seed, "options": options})
        return self._answer()

    def step_async(self, action) -> None:
        self._request("step", action)
        self._pending = True

    def step_wait(self):
        if not self._pending:
            raise RuntimeError("no step in flight: call step_async() first")
        self._pending = False
        return self._answer()

    def step(self, action):
        self.step_async(action)
        return self.step_wait()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._pending:
                self._pending = False
                self._conn.recv()
            self._send.send(("close", None))
            if self._conn.poll(10.0):
                self._conn.recv()
        except (EOFError, OSError):
            pass
        self._send.close()
        self._conn.close()
        try:
            self._proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self._kill()

    def _kill(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(timeout=5.0)

    def __del__(self):
        with contextlib.suppress(Exception):  # interpreter shutdown
            self.close()


def start_envs(task: str, seeds: list[int | None], **overrides: Any) -> list[ProcessEnv]:
    """One ProcessEnv of `task` per seed, started at once (each start waits on its worker's
    pipe with the GIL released); if one fails to start, the others are closed and its error
    raised."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=max(1, len(seeds))) as pool:
        futures = [pool.submit(ProcessEnv, task, seed, **overrides) for seed in seeds]
    started, error = [], None
    for f in futures:
        try:
            started.append(f.result())
        except BaseException as exc:  # noqa: BLE001 - re-raised below, after the cleanup
            error = error or exc
    if error is not None:
        for env in started:
            env.close()
        raise error
    return started


def step_all(envs: list, actions) -> list[tuple]:
    """Step every env with its action; process envs run their steps in parallel."""
    out: list[tuple | None] = [None] * len(envs)
    for i, env in enumerate(envs):
        if isinstance(env, ProcessEnv):
            env.step_async(actions[i])
    for i, env in enumerate(envs):
        out[i] = env.step_wait() if isinstance(env, ProcessEnv) else env.step(actions[i])
    return out



class _Pipes:
    """The worker's end: receive on the parent's pipe, answer on its own."""

    def __init__(self, read_fd: int, write_fd: int):
        self._r = Connection(read_fd, writable=False)
        self._w = Connection(write_fd, readable=False)
        self.recv, self.send = self._r.recv, self._w.send


if __name__ == "__main__":
    _serve(_Pipes(int(sys.argv[1]), int(sys.argv[2])))
