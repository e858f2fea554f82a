"""Samples-per-insert rate limiter (Reverb's MinSize / SampleToInsertRatio), thread-safe.

Invariant. With ``inserts`` and ``samples`` the totals recorded so far, spi =
``samples_per_insert`` and eb = ``error_buffer``, the limiter tracks

    diff = spi * inserts - samples

and keeps it inside [min_diff, max_diff], where min_diff = spi*min_size - eb and max_diff =
spi*min_size + eb (Reverb's SampleToInsertRatio with a scalar error_buffer). That is, once
``min_size`` items have been inserted,

    | spi * (inserts - min_size) - samples | <= error_buffer.

- Sampling is blocked while inserts < min_size (stage 1, as Reverb's MinSize), and whenever
  sampling n more would push diff below min_diff (the learner is ahead of the actors).
- Inserting n is blocked whenever it would push diff above max_diff (the actors are ahead of
  the learner). Inserts are never blocked in stage 1 (inserts < min_size), so the one insert
  that completes stage 1 may overshoot max_diff by at most spi*(n-1); every later insert
  that is allowed keeps diff <= max_diff. The lower bound always holds in stage 2.
- ``samples_per_insert`` None or 0: no ratio, only the min size (inserts never blocked).

Liveness: an insert of n and a sample of m can both be blocked at once unless
``n*spi + m <= 2*eb``; choose eb at least that large for the chunk size and batch size in use
(for n = m = 1 this is Reverb's ``2*eb >= 2*max(1, spi)``, checked in the constructor).
Every wait has a required timeout: nothing here blocks forever.

Use: ``try_sample(n, timeout)`` / ``try_insert(n, timeout)`` wait and record atomically (any
number of threads). ``wait_can_*`` then ``sample``/``insert`` is race-free when one thread
inserts and one thread samples; ``insert``/``sample`` always record (the counts stay true);
``unsample`` takes back samples whose batch could not be served. ``max_sample`` (2 x
error_buffer) is the most one sample can ever take: a larger request can never be served and
should be refused at once, not waited for.
"""

from __future__ import annotations

import threading


class RateLimiter:
    """Keeps spi*inserts - samples within error_buffer of spi*min_size; see module docstring."""

    def __init__(
        self,
        min_size: int,
        samples_per_insert: float | None = None,
        error_buffer: float | None = None,
    ) -> None:
        if isinstance(min_size, bool) or int(min_size) != min_size or min_size < 1:
            raise ValueError(f"min_size must be a positive integer, got {min_size!r}")
        self.min_size = int(min_size)
        spi = 0.0 if samples_per_insert is None else float(samples_per_insert)
        if spi < 0 or spi != spi or spi == float("inf"):
            raise ValueError(f"samples_per_insert must be None or a finite float >= 0, got {spi}")
        self.samples_per_insert = spi
        if spi > 0:
            if error_buffer is None:
                raise ValueError("error_buffer is required when samples_per_insert > 0")
            eb = float(error_buffer)
            if not eb >= max(1.0, spi):
                raise ValueError(
                    f"error_buffer must be >= max(1, samples_per_insert) = {max(1.0, spi)} "
                    f"(smaller values can block both inserts and samples), got {error_buffer}"
                )
            self.error_buffer = eb
            self.min_diff = spi * self.min_size - eb
            self.max_diff = spi * self.min_size + eb
        else:
            self.error_buffer = float("inf")
            self.min_diff = float("-inf")
            self.max_diff = float("inf")
        self.inserts = 0
        self.samples = 0
        self._closed = False
        self._cond = threading.Condition()

    # ------------------------------------------------------------------ state
    @property
    def diff(self) -> float:
        """spi * inserts - samples."""
        with self._cond:
            return self.samples_per_insert * self.inserts - self.samples

    def can_insert(self, n: int = 1) -> bool:
        n = _count(n)
        with self._cond:
            return self._can_insert(n)

    def can_sample(self, n: int = 1) -> bool:
        n = _count(n)
        with self._cond:
            return self._can_sample(n)

    def _can_insert(self, n: int) -> bool:
        if self._closed or self.samples_per_insert == 0 or self.inserts < self.min_size:
            return True
        return self.samples_per_insert * (self.inserts + n) - self.samples <= self.max_diff

    def _can_sample(self, n: int) -> bool:
        if self._closed:
            return True
        if self.inserts < self.min_size:
            return False
        return self.samples_per_insert * self.inserts - (self.samples + n) >= self.min_diff

    # ------------------------------------------------------------------ record
    def insert(self, n: int = 1) -> None:
        """Record n inserted items (always; check can_insert/wait_can_insert first)."""
        n = _count(n)
        with self._cond:
            self.inserts += n
            self._cond.notify_all()

    def sample(self, n: int = 1) -> None:
        """Record n sampled items (always; check can_sample/wait_can_sample first)."""
        n = _count(n)
        with self._cond:
            self.samples += n
            self._cond.notify_all()

    def unsample(self, n: int = 1) -> None:
        """Take back n samples recorded (by ``try_sample``) for a batch that was not served."""
        n = _count(n)
        with self._cond:
            self.samples -= min(n, self.samples)
            self._cond.notify_all()

    @property
    def max_sample(self) -> float:
        """The most items one sample can ever take at once: ``2 * error_buffer`` with a ratio
        (diff never exceeds max_diff, and a sample may not take it below min_diff; only the
        insert that completes stage 1 can overshoot, once), unbounded without one. A larger
        request can never be served: fail it at once rather than wait."""
        return self.max_diff - self.min_diff

    # ------------------------------------------------------------------ wait
    def wait_can_insert(self, n: int, timeout: float) -> bool:
        """Wait until inserting n is allowed; False if ``timeout`` seconds pass first."""
        n, timeout = _count(n), _timeout(timeout)
        with self._cond:
            return self._cond.wait_for(lambda: self._can_insert(n), timeout)

    def wait_can_sample(self, n: int, timeout: float) -> bool:
        """Wait until sampling n is allowed; False if ``timeout`` seconds pass first."""
        n, timeout = _count(n), _timeout(timeout)
        with self._cond:
            return self._cond.wait_for(lambda: self._can_sample(n), timeout)

    def try_insert(self, n: int, timeout: float) -> bool:
        """Wait (up to ``timeout``) until inserting n is allowed, then record it atomically."""
        n, timeout = _count(n), _timeout(timeout)
        with self._cond:
            if not self._cond.wait_for(lambda: self._can_insert(n), timeout):
                return False
            self.inserts += n
            self._cond.notify_all()
            return True

    def try_sample(self, n: int, timeout: float) -> bool:
        """Wait (up to ``timeout``) until sampling n is allowed, then record it atomically."""
        n, timeout = _count(n), _timeout(timeout)
        with self._cond:
            if not self._cond.wait_for(lambda: self._can_sample(n), timeout):
                return False
            self.samples += n
            self._cond.notify_all()
            return True

    def close(self) -> None:
        """Release every waiter and stop limiting (for shutdown)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def state(self) -> dict:
        """A snapshot for metrics."""
        with self._cond:
            return {
                "inserts": self.inserts,
                "samples": self.samples,
                "diff": self.samples_per_insert * self.inserts - self.samples,
                "min_diff": self.min_diff,
                "max_diff": self.max_diff,
                "can_sample": self._can_sample(1),
                "can_insert": self._can_insert(1),
            }


def _count(n: int) -> int:
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"count must be an integer >= 0, got {n!r}")
    return int(n)


def _timeout(timeout: float) -> float:
    if timeout is None:
        raise ValueError("timeout is required (seconds >= 0): waits are never unbounded")
    t = float(timeout)
    if not t >= 0 or t == float("inf"):
        raise ValueError(f"timeout must be finite seconds >= 0, got {timeout!r}")
    return t

