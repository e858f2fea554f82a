"""A role process that a supervisor (`vtt up`) started stops when that supervisor dies.

The roles run in sessions of their own (a Ctrl-C on the terminal reaches the supervisor
only), so nothing else would end them if the supervisor were killed (SIGKILL, the OOM
killer): they would keep training orphaned, holding the run folder and the replay's data in
the way of `vtt up --resume`. The supervisor puts its pid in the environment of every role
(`supervised_env`); the role, first thing in `vtt`'s main, asks the kernel for SIGTERM when
its parent dies (Linux `prctl(PR_SET_PDEATHSIG)`), so it checkpoints and exits as on a stop.
A supervisor that died before that call is seen by the parent pid having changed. The kernel
sends the signal when the *thread* that started the role ends: `vtt up` and `vtt experiment`
start their roles from their main threads.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

SUPERVISOR_PID = "VTT_SUPERVISOR_PID"
PR_SET_PDEATHSIG = 1


def supervised_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a role started by this process."""
    return {**(os.environ if env is None else env), SUPERVISOR_PID: str(os.getpid())}


def follow_supervisor() -> bool:
    """In a role started with `supervised_env`: SIGTERM to this process when the supervisor
    dies (now, if it already has). The variable is removed so that this process's own
    children do not inherit it. Returns whether there was a supervisor to follow."""
    value = os.environ.pop(SUPERVISOR_PID, None)
    if value is None or not value.isdigit() or not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        return False
    if os.getppid() != int(value):  # the supervisor died before the prctl
        os.kill(os.getpid(), signal.SIGTERM)
    return True
