"""One role (replay, learner or actor) as its own process: what `vtt replay`, `vtt learner`
and `vtt actor` share around the service object they build.

    with RoleProcess("learner", zenoh_config(args)) as proc:
        learner = Learner(proc.session, cfg, agent_cfg, proc.metrics)
        proc.closes(learner.close)                   # runs first when the block ends
        learner.start()
        proc.serve(args.metrics_port, args.metrics_addr, f"learner ready run={cfg.run}",
                   lambda: learner_line(t0, learner), args.progress_every)
        summary = learner.run(proc.stop)

On entry: INFO logging on stderr, a stop event set by SIGINT/SIGTERM (the service ends its
current step, then the block), the Zenoh session and the role's Prometheus registry. `serve`
opens the /metrics endpoint, prints the ready line (with the endpoint's URL) and starts the
progress line. On exit, whatever happened: the progress line stops, the closers registered
with `closes` run (last registered first), then the metrics endpoint and the session close,
and the process has `exit_watchdog.EXIT_GRACE_S` to end.
"""

from __future__ import annotations

import logging
import sys
import threading
from collections.abc import Callable

from services.builder import install_stop_signals
from services.launch import exit_watchdog
from services.metrics import ServiceMetrics, serve_metrics
from services.progress import start_progress
from services.transport import ZenohConfig, open_session

log = logging.getLogger(__name__)


class RoleProcess:
    def __init__(self, role: str, zenoh: ZenohConfig, out=sys.stderr):
        self.role = role
        self.zenoh = zenoh
        self.out = out
        self.stop: threading.Event | None = None
        self.session = None
        self.metrics = ServiceMetrics(role)
        self.http = None
        self._progress_done = threading.Event()
        self._closers: list[Callable[[], object]] = []

    def __enter__(self) -> RoleProcess:
        logging.basicConfig(level=logging.INFO, stream=self.out,
                            format="%(asctime)s %(name)s %(levelname)s %(message)s")
        self.stop = install_stop_signals()
        self.session = open_session(self.zenoh)
        return self

    def closes(self, close: Callable[[], object]) -> None:
        """Run `close()` when the block ends (before the endpoint and the session close)."""
        self._closers.append(close)

    def serve(self, metrics_port: int | None, metrics_addr: str, ready: str,
              line: Callable[[], str], progress_every_s: float) -> None:
        """The /metrics endpoint, the ready line on stderr and the progress line."""
        self.http = serve_metrics(metrics_port, [self.metrics.registry], self.role,
                                  addr=metrics_addr)
        print(ready + (f" metrics={self.http.url}" if self.http else ""), file=self.out,
              flush=True)
        start_progress(line, progress_every_s, self._progress_done, out=self.out,
                       name=f"{self.role}-progress")

    def __exit__(self, exc_type, exc, tb) -> None:
        self._progress_done.set()
        failed: list[Exception] = []
        for close in reversed(self._closers):  # each runs, whichever failed before it
            try:
                close()
            except Exception as error:
                log.exception("%s: closing failed", self.role)
                failed.append(error)
        if self.http is not None:
            self.http.close()
        self.session.close()
        exit_watchdog.arm()  # what is left is teardown: it must not keep the process alive
        if failed and exc_type is None:
            raise failed[0]
