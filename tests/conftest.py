"""Shared test fixtures: free loopback ports for real Zenoh sessions."""

from __future__ import annotations

import pytest

from services.ports import free_port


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
