"""A sim env in a worker process: the same episodes as in-process, clear errors, no orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from vtt import envs
from vtt.envs.worker import EnvWorkerError, ProcessEnv, step_all


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its parent) counts as gone
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] != "Z"


def test_worker_env_matches_in_process_env():
    worker, inline = ProcessEnv("reach", seed=5), envs.make("reach", seed=5)
    try:
        assert worker.action_space == inline.action_space
        assert worker.max_episode_steps == inline.max_episode_steps
        assert worker.task == "reach" and worker.action_dim == 3
        a, _ = worker.reset()
        b, _ = inline.reset()
        np.testing.assert_array_equal(a["rgb"], b["rgb"])
        rng = np.random.default_rng(0)
        for _ in range(12):
            action = rng.uniform(-1, 1, 3).astype(np.float32)
            (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = step_all([worker, inline],
                                                                  [action, action])
            np.testing.assert_array_equal(oa["rgb"], ob["rgb"])
            np.testing.assert_array_equal(oa["wrench"], ob["wrench"])
            assert (ra, ta, ua, ia["success"]) == (rb, tb, ub, ib["success"])
            if ta or ua:
                worker.reset()
                inline.reset()
        seeded, _ = worker.reset(seed=77)
        again, _ = inline.reset(seed=77)
        np.testing.assert_array_equal(seeded["rgb"], again["rgb"])
    finally:
        worker.close()
        inline.close()
    assert worker._proc.returncode == 0


def test_env_error_is_raised_in_the_parent_and_the_worker_goes_on():
    env = ProcessEnv("reach", seed=0)
    try:
        env.reset()
        with pytest.raises(RuntimeError, match=r"action must have shape \(3,\)"):
            env.step(np.zeros(5, np.float32))
        env.step(np.zeros(3, np.float32))  # still serving
        with pytest.raises(ValueError, match="unknown task"):
            ProcessEnv("no_such_task")
    finally:
        env.close()


def test_a_dead_worker_raises_env_worker_error():
    env = ProcessEnv("reach", seed=0)
    env.reset()
    os.kill(env.pid, signal.SIGKILL)
    with pytest.raises(EnvWorkerError, match=r"died, exit code -9"):
        env.step(np.zeros(3, np.float32))
    env.close()


def test_the_worker_exits_when_its_parent_dies():
    code = ("import os, sys; from vtt.envs.worker import ProcessEnv; "
            "e = ProcessEnv('reach', seed=0); print(e.pid, flush=True); os._exit(0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip().isdigit(), "the worker printed on the parent's stdout"
    pid = int(out.stdout.strip())
    deadline = time.monotonic() + 20
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pid), "the env worker outlived its parent"


def test_a_ctrl_c_at_the_terminal_reaches_the_parent_and_not_its_env_workers():
    """A SIGINT to the foreground process group (what a terminal's Ctrl-C sends) interrupts
    the parent; its env still steps afterwards, so the parent can stop in order."""
    code = (
        "import signal, sys, time, numpy as np\n"
        # as a process started from a terminal has it: a test run launched in the background
        # of a non-interactive shell inherits SIGINT ignored, and Python then leaves it so
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "from vtt.envs.worker import ProcessEnv\n"
        "e = ProcessEnv('reach', seed=0); e.reset()\n"
        # 'ready' inside the try: the SIGINT it lets the test send may land before print returns
        "try:\n"
        "    print('ready', flush=True)\n"
        "    time.sleep(60)\n"
        "except KeyboardInterrupt:\n"
        "    e.step(np.zeros(3, np.float32)); print('stepped after ctrl-c', flush=True)\n"
        "e.close()\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        os.killpg(proc.pid, signal.SIGINT)  # the whole group, as the terminal does
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stepped after ctrl-c" in out
    assert "KeyboardInterrupt" not in err
