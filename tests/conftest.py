"""Shared test fixtures: free loopback ports for real Zenoh sessions."""

from __future__ import annotations

import os

import pytest

from services.launch.ports import free_port

# Tests that left the pytest process's main thread under a real-time scheduling policy
# (SCHED_FIFO/RR): every process a later test starts would inherit it, and real-time
# processes on a 2-core host starve each other (a stopped learner stayed alive for minutes;
# docs/RESULTS.md, "a stopped learner that stayed alive"). Reset after each test, named at
# the end of the run.
_LEFT_REAL_TIME: list[str] = []


@pytest.fixture(autouse=True)
def _normal_scheduling(request):
    yield
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        _LEFT_REAL_TIME.append(request.node.nodeid)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def pytest_terminal_summary(terminalreporter):
    if _LEFT_REAL_TIME:
        terminalreporter.write_line("tests that left the main thread under a real-time policy "
                                    f"(reset after each): {', '.join(_LEFT_REAL_TIME)}")


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    """Each test its own user cache (the random baseline's, vtt/learning/baseline_cache.py):
    no test hits an entry another test, or an earlier run of the suite, left."""
    monkeypatch.setenv("VTT_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture
def port() -> int:
    return free_port()


def terminate(proc, timeout: float = 30.0) -> int:
    """SIGTERM a subprocess.Popen, wait up to `timeout` s, then kill it; its exit code."""
    import signal
    import subprocess

    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait(timeout=10)


# A third-party banner some imports print on stderr (pybullet's C extension); not ours.
BANNERS = ("pybullet build time",)


def error_lines(stderr: str) -> list[str]:
    """stderr's lines without blank ones and the import banners."""
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith(BANNERS)]


def user_error(capsys, argv: list[str]) -> str:
    """Run `vtt argv` in this process; assert it refused with exit status 2 and exactly one
    `vtt <command>: error: ...` line on stderr; return that line."""
    from services.cli import main

    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors exit from inside parse_args
        code = exc.code
    lines = error_lines(capsys.readouterr().err)
    assert code == 2, (argv, code, lines)
    assert len(lines) == 1 and ": error: " in lines[0], (argv, lines)
    assert lines[0].startswith("vtt"), lines
    return lines[0]
