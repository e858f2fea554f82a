"""The learner's periodic evaluations in a process of their own, beside the updates.

    worker = EvalWorker("reach", agent_cfg, episodes=20, seed=10_000)
    worker.submit({"env_steps": 3000}, agent.actor_weights(), random=True)
    ...                                        # the learner keeps updating meanwhile
    done = worker.poll()                       # None until the answer is in; then
    tag, answer = done                         # answer["result"], ["random"], ["episodes"],
    worker.close()                             # ["recordings"], ["env_overrides"]

Acme's evaluator node, for one learner: the evaluation (`vtt.learning.evaluation.Evaluator`,
with its own env worker processes) runs in a fresh interpreter (`python -m
vtt.learning.eval_worker`, one torch thread) on a copy of the weights it was given, while the
learner's loop goes on updating; the learner matches the answer to the weights' version by the
`tag` it submitted. One evaluation is in flight at a time. `random=True` also runs the
uniform random policy on the same episodes first (the baseline, once per run).

`cancel()` stops the evaluation in flight within a step (the worker checks its pipe at every
step, as `Evaluator`'s `stop`); its answer is then `None`. An exception in the worker comes
back as `EvalWorkerError` with the worker's traceback; a worker that dies raises it too, with
its exit code. The worker exits when the learner closes the pipe or dies. It runs in a
session of its own, with its env workers: a Ctrl-C on the terminal (or `timeout` signalling
its process group) reaches the learner, which cancels the evaluation and closes the worker,
instead of killing the worker's envs under it.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import traceback
from multiprocessing.connection import Connection

START_TIMEOUT_S = 180.0  # an interpreter importing torch and building envs, on a loaded host


class EvalWorkerError(RuntimeError):
    """The evaluation worker failed, died or did not start."""


class _PipeStop:
    """The worker's `stop` for an Evaluator: set once a message arrives on the pipe (a
    cancel, or the learner gone); that message is kept for the serving loop."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self.message = None

    def is_set(self) -> bool:
        if self.message is not None:
            return True
        if self.conn.poll(0):
            try:
                self.message = self.conn.recv()
            except (EOFError, OSError):
                self.message = ("close", None)
        return self.message is not None


def _send(conn: Connection, message) -> bool:
    """Send to the learner; False once it has closed its end (a close during an evaluation)."""
    try:
        conn.send(message)
        return True
    except OSError:
        return False


def _serve(conn_in: Connection, conn_out: Connection) -> None:
    """The worker's loop: build the evaluator, then answer evaluation requests."""
    try:
        import torch

        torch.set_num_threads(1)
        from vtt.config import from_dict
        from vtt.learning.evaluation import Evaluator

        task, agent_cfg, kwargs = conn_in.recv()
        evaluator = Evaluator(task, from_dict(agent_cfg), **kwargs)
    except BaseException:
        _send(conn_out, ("error", traceback.format_exc()))
        return
    if not _send(conn_out, ("ready", None)):
        evaluator.close()
        return
    from vtt.learning.evaluation import EvaluationStopped

    try:
        message = None
        while True:
            if message is None:
                try:
                    message = conn_in.recv()
                except (EOFError, OSError):
                    return
            cmd, arg = message
            message = None
            if cmd == "close":
                return
            if cmd == "cancel":  # nothing in flight: the answer was already sent
                continue
            stop = _PipeStop(conn_in)
            try:
                random = evaluator.evaluate_random(stop=stop) if arg["random"] else None
                result = evaluator.evaluate(arg["weights"], stop=stop)
                answer = ("ok", {"tag": arg["tag"], "result": result, "random": random,
                                 "episodes": evaluator.last_episodes,
                                 "recordings": evaluator.last_recordings,
                                 "env_overrides": evaluator.env_overrides})
            except EvaluationStopped:
                answer = ("stopped", {"tag": arg["tag"]})
            except Exception:
                answer = ("error", traceback.format_exc())
            if not _send(conn_out, answer):
                return
            if stop.message is not None and stop.message[0] != "cancel":
                message = stop.message  # a close (or a request) that came during the run
    finally:
        evaluator.close()


class EvalWorker:
    """An `Evaluator(task, agent_cfg, **kwargs)` in a worker process."""

    def __init__(self, task: str, agent_cfg, **kwargs):
        from vtt.config import to_dict
        from vtt.envs.worker import spawn_worker

        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self._proc, self._send, self._conn = spawn_worker("vtt.learning.eval_worker", env)
        self.in_flight: dict | None = None  # the tag of the evaluation running, if any
        self._ready = False
        self._send.send((task, to_dict(agent_cfg), kwargs))

    @property
    def pid(self) -> int:
        return self._proc.pid

    def _answer(self, timeout: float | None):
        """The worker's next message, or None if none came within `timeout` s."""
        if not self._conn.poll(timeout):
            return None
        try:
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            code = None
            with contextlib.suppress(subprocess.TimeoutExpired):
                code = self._proc.wait(timeout=5)
            raise EvalWorkerError(f"the evaluation worker (pid {self._proc.pid}) died, exit "
                                  f"code {code}") from exc

    def _wait_ready(self) -> None:
        if self._ready:
            return
        status, value = self._answer(START_TIMEOUT_S) or ("timeout", None)
        if status != "ready":
            self.close()
            raise EvalWorkerError("the evaluation worker did not start: " + (
                value or f"no answer in {START_TIMEOUT_S:.0f} s"))
        self._ready = True

    def submit(self, tag: dict, weights, random: bool = False) -> None:
        """Start evaluating `weights` ({'encoder.*', 'actor.*': tensor}, as
        `SlacAgent.actor_weights` gives them); `tag` comes back with the answer. One
        evaluation at a time."""
        from vtt.weights import to_numpy

        if self.in_flight is not None:
            raise RuntimeError(f"an evaluation is in flight already: {self.in_flight}")
        self._wait_ready()
        self._send.send(("evaluate", {"tag": dict(tag), "weights": to_numpy(weights),
                                      "random": random}))
        self.in_flight = dict(tag)

    def poll(self, timeout: float = 0.0):
        """(tag, answer) once the evaluation in flight has ended (answer None: it was
        cancelled), else None."""
        if self.in_flight is None:
            return None
        message = self._answer(timeout)
        if message is None:
            return None
        status, value = message
        tag, self.in_flight = self.in_flight, None
        if status == "error":
            raise EvalWorkerError(f"the evaluation of {tag} failed in its worker:\n{value}")
        return tag, (value if status == "ok" else None)

    def wait(self, stop=None, every_s: float = 0.2):
        """Block until the evaluation in flight ends; cancel it once `stop` is set."""
        cancelled = False
        while self.in_flight is not None:
            done = self.poll(every_s)
            if done is not None:
                return done
            if stop is not None and stop.is_set() and not cancelled:
                self.cancel()
                cancelled = True
        return None

    def cancel(self) -> None:
        if self.in_flight is not None:
            with contextlib.suppress(OSError):
                self._send.send(("cancel", None))

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop the worker (an evaluation in flight ends without an answer); SIGKILL after
        `timeout_s`."""
        with contextlib.suppress(OSError):
            self._send.send(("close", None))
        for conn in (self._send, self._conn):  # an answer still being written fails at once
            with contextlib.suppress(OSError):
                conn.close()
        try:
            self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self.in_flight = None


def main(argv: list[str]) -> None:
    conn_in = Connection(int(argv[0]), writable=False)
    conn_out = Connection(int(argv[1]), readable=False)
    _serve(conn_in, conn_out)


if __name__ == "__main__":
    main(sys.argv[1:])
