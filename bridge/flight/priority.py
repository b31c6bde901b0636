"""Scheduling of the control loop's thread: SCHED_FIFO for the loop, SCHED_OTHER for helpers."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable

log = logging.getLogger(__name__)


def set_realtime_priority(priority: int) -> bool:
    """Run the calling thread (the control loop) under SCHED_FIFO at ``priority`` (1..99).

    On a loaded machine the scheduler otherwise preempts the loop for tens of ms between a
    telemetry packet and its command (measured: p99 40 ms at a load of 6 on 2 cores, 0.9 ms
    with SCHED_FIFO). The loop blocks in ``select`` between packets, so it cannot starve the
    machine. Returns False (and logs why) where the OS does not permit it.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, PermissionError, OSError) as exc:
        log.warning("real-time priority not available (%s); running at normal priority", exc)
        return False
    return True


def apply_rt_priority(priority: int, say: Callable[[str], None]) -> None:
    """``fly --rt-priority N``: 0 leaves the loop at normal priority; 1..99 asks for SCHED_FIFO
    (says so when granted).

    Raises
    ------
    FlightError
        ``priority`` outside 0 .. 99.
    """
    if not priority:
        return
    if not 1 <= priority <= 99:
        from quadpayload.bridge.flight.config import FlightError

        raise FlightError("--rt-priority must be within 1 .. 99")
    if set_realtime_priority(priority):
        say(f"control loop at SCHED_FIFO priority {priority}")


def normal_priority() -> None:
    """Put the calling thread back under SCHED_OTHER (for CPU-heavy helpers like synthesis)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, PermissionError, OSError):
        pass
