"""Pacing of the physics: real time (wall clock) or lockstep (one control period per command).

The vehicle's own time (``time_boot``) is always the physics time, ``tick * dt``. In real
time, tick k is due at wall time ``start + k * dt``; the clock measures how late each tick
runs. In lockstep there is no wall-clock relation at all: the runtime advances the physics
by one control period per motor command, as fast as the loop allows.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

#: Late ticks remembered with their due times (10 s of every tick late at 1 kHz).
LATE_LOG_MAX = 10_000


@dataclass
class TickStats:
    """Lateness of real-time ticks (how long after its due time each tick started).

    ``late_log`` keeps (due time on ``time.monotonic()``, s; lateness, s) of the first
    ``LATE_LOG_MAX`` ticks late by more than 1 ms: the monotonic clock is the machine's, so
    another process can tell whether it was held up at the same moments.
    """

    ticks: int = 0
    late_1ms: int = 0
    max_late_s: float = 0.0
    total_late_s: float = 0.0
    late_log: list[tuple[float, float]] = field(default_factory=list)

    def record(self, late_s: float, due_s: float = math.nan) -> None:
        self.ticks += 1
        if late_s > 1e-3:
            self.late_1ms += 1
            if len(self.late_log) < LATE_LOG_MAX:
                self.late_log.append((due_s, late_s))
        if late_s > self.max_late_s:
            self.max_late_s = late_s
        self.total_late_s += max(late_s, 0.0)

    @property
    def late_fraction(self) -> float:
        return self.late_1ms / self.ticks if self.ticks else 0.0

    def as_dict(self) -> dict[str, float]:
        return {
            "ticks": self.ticks,
            "late_1ms": self.late_1ms,
            "late_fraction": self.late_fraction,
            "max_late_ms": self.max_late_s * 1e3,
            "mean_late_ms": (self.total_late_s / self.ticks * 1e3) if self.ticks else 0.0,
            "late_log_monotonic_s": [list(entry) for entry in self.late_log],
        }


class RealTimeClock:
    """Ticks of ``dt_s`` paced by the monotonic wall clock.

    Parameters
    ----------
    dt_s
        Tick period, s.
    max_backlog_s
        If the loop falls further behind than this (e.g. the process was stopped), the
        schedule restarts from now instead of running a burst of ticks to catch up.
    monotonic
        The wall clock, s (``time.monotonic``; injectable, so the pacing can be checked
        against a clock that only moves when told to).
    """

    def __init__(
        self,
        dt_s: float,
        max_backlog_s: float = 0.5,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.dt_s = dt_s
        self.max_backlog_s = max_backlog_s
        self.stats = TickStats()
        self._now = monotonic
        self._start = monotonic()
        self._k = 0

    @property
    def next_due(self) -> float:
        return self._start + self._k * self.dt_s

    def wait_for_tick(
        self, wait: Callable[[float], None], service: Callable[[], None], max_ticks: int = 1
    ) -> int:
        """Return when the next tick is due, serving I/O while waiting; the number of ticks
        to run now.

        ``wait(timeout_s)`` blocks until input or the timeout; ``service()`` handles input.
        After a stall more than one tick is overdue: up to ``max_ticks`` of them are handed
        out at once (each one's lateness recorded), so the caller can run them as one batch
        and be back on schedule sooner than tick by tick.
        """
        while True:
            remaining = self.next_due - self._now()
            if remaining <= 0:
                break
            wait(remaining)
            service()
        now = self._now()
        if now - self.next_due > self.max_backlog_s:
            self._start = now - self._k * self.dt_s
        n = 0
        while n < max_ticks:
            due = self.next_due
            if n and due > now:
                break
            self.stats.record(max(now - due, 0.0), due)
            self._k += 1
            n += 1
        return n


class LockstepClock:
    """No wall clock: the runtime advances time by whole control periods."""

    def __init__(self, dt_s: float, period_s: float) -> None:
        ratio = period_s / dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"lockstep period {period_s} s must be a whole number of physics steps of {dt_s} s"
            )
        self.dt_s = dt_s
        self.period_s = period_s
        self.steps_per_period = int(round(ratio))
