"""A process whose work is done exits within EXIT_GRACE_S, or it dumps every thread's stack
on stderr and exits 1.

A role that stopped (its service closed, its summary printed) has nothing left to do but
drop its objects and let the interpreter finish. Should that teardown block (a native
library's destructor waiting on one of its own threads, a thread that never ends) the process
would stay alive after its work, and a supervisor or a test waiting for it would wait
forever. `arm()` starts faulthandler's watchdog: a C thread that needs neither the GIL nor
the interpreter's cooperation, so it fires even where Python code can no longer run. What it
prints (`Timeout (0:00:10)!` and each thread's Python stack) says where the teardown hung.
A process that exits in time cancels it on the way out.

It cannot see the last part of a normal exit: the interpreter cancels it while it
finalizes, before the C library's exit handlers run, and a thread the kernel cannot end
(the real-time threads of Zenoh's shared-memory transport, which `services.transport` now
keeps off, were one) is out of its reach too; `services.launch.cluster.process_stacks` shows such
a process from the outside.

Only a process that `vtt` itself started arms it: `services.cli.main` calls `enable()` when
it runs the process's own command line, so a role or a test calling the same code inside a
longer-lived Python process (pytest, a notebook) is never cut short.
"""

from __future__ import annotations

import faulthandler
import sys

EXIT_GRACE_S = 10.0
_enabled = False


def enable() -> None:
    """This process is a `vtt` command's own: `arm()` takes effect from now on."""
    global _enabled
    _enabled = True


def arm(seconds: float = EXIT_GRACE_S) -> None:
    """From now on the process has `seconds` to end (re-arming restarts the count); a
    no-op unless `enable()` was called."""
    if not _enabled:
        return
    try:
        faulthandler.dump_traceback_later(seconds, exit=True, file=sys.stderr)
    except (ValueError, AttributeError, OSError):  # stderr closed or not a real file
        faulthandler.dump_traceback_later(seconds, exit=True, file=sys.__stderr__)

