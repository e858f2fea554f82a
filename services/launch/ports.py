"""Free TCP ports on 127.0.0.1, for the supervisors, the process harness, benches and tests."""

from __future__ import annotations

import socket

from services.errors import UserError


def free_port(preferred: int | None = None) -> int:
    """`preferred` when it can be bound on 127.0.0.1, else a port the kernel picks.

    As the router's listener does, a port whose last connections are in TIME_WAIT (a run just
    stopped) counts as free; one that something listens on does not, on Linux."""
    for candidate in ([preferred] if preferred else []) + [0]:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", candidate))
            except OSError:
                continue
            return s.getsockname()[1]
    raise UserError("no free TCP port on 127.0.0.1")
