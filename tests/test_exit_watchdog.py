"""A process whose teardown blocks after `exit_watchdog.arm` dumps its stacks and exits 1."""

import subprocess
import sys
import time

HUNG = """
import threading, time
from services.launch import exit_watchdog
exit_watchdog.enable()
exit_watchdog.arm(1.0)
threading.Thread(target=time.sleep, args=(120,), name="never-ends").start()
"""


def test_a_hung_teardown_dumps_the_stacks_and_exits_1():
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", HUNG], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert time.monotonic() - t0 < 30
    assert "Timeout (0:00:01)!" in proc.stderr and "in run" in proc.stderr, proc.stderr


def test_a_process_that_ends_in_time_exits_with_its_own_code():
    code = "from services.launch import exit_watchdog\nexit_watchdog.enable()\nexit_watchdog.arm(5.0)\nraise SystemExit(3)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 3 and "Timeout" not in proc.stderr, proc.stderr


def test_arm_is_a_no_op_in_a_process_that_did_not_enable_it():
    code = ("import time\nfrom services.launch import exit_watchdog\nexit_watchdog.arm(0.5)\n"
            "time.sleep(2)\nprint('alive')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "alive" in proc.stdout, proc.stderr

