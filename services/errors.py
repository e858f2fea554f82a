"""User errors: what a command refuses because of its input or its surroundings.

A command raises `UserError(message)` for anything the user can fix (a bad flag value, a run
folder that does not exist or cannot be written, an endpoint nothing listens on, a port in
use, a missing config file); `vtt` prints it as one line, `vtt <command>: error: <message>`,
and exits 2, like argparse's own errors. `vtt --debug ...` (or `--debug` after the command)
shows the traceback instead. Anything else is a defect and keeps its traceback.

`zenoh_message(exc)` shortens a Zenoh error to its first clause: the Rust source location
it carries means nothing to a user.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

EXIT_USER_ERROR = 2  # argparse's exit status for a usage error
_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")
_JSON5_MESSAGE = re.compile(r'msg: "((?:[^"\\]|\\.)*)"')


class UserError(Exception):
    """Input or surroundings the user can fix; printed as one line, no traceback."""


class DemoError(ValueError):
    """A demonstration folder that is missing, unfinished, corrupt or does not fit the run
    (services/data/demos.py, and the LeRobot datasets read as one: services/data/lerobot.py)."""


def zenoh_message(exc: BaseException) -> str:
    """A Zenoh error's text without its Rust source locations (and a JSON5 error's message
    without the Rust structure around it)."""
    text = str(exc)
    json5 = _JSON5_MESSAGE.search(text)
    if json5:
        text = json5.group(1)
    return " ".join(_RUST_LOCATION.sub("", text).split())


def writable_dir(path: str | Path, what: str) -> Path:
    """Create `path` (and its parents) if needed and check that files can be written there;
    a UserError naming `what` (e.g. "--run-dir") otherwise."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{what} {folder}: cannot create it: {exc.strerror or exc}") from exc
    if not folder.is_dir():
        raise UserError(f"{what} {folder}: not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"{what} {folder}: not writable")
    return folder
