"""Real-time pacing: how late each physics tick starts, and when the late ones were due."""

from __future__ import annotations

import time

from sim.clock import LATE_LOG_MAX, RealTimeClock, TickStats


def _no_input(timeout_s: float) -> None:
    time.sleep(timeout_s)


def test_a_stall_makes_the_ticks_due_during_it_late_and_logs_when_they_were_due():
    clock = RealTimeClock(1e-3)
    for _ in range(5):
        clock.wait_for_tick(_no_input, lambda: None)
    stall_start = time.monotonic()
    time.sleep(0.006)  # the process is held up for 6 ms
    stall_end = time.monotonic()
    for _ in range(10):
        clock.wait_for_tick(_no_input, lambda: None)
    stats = clock.stats
    assert stats.ticks == 15
    assert len(stats.late_log) == stats.late_1ms
    assert all(late_s > 1e-3 for _, late_s in stats.late_log)
    # The ticks due in the first ~5 ms of the stall started only after it, and say so.
    # (Ticks outside it may be late too on a busy machine: they are not counted here.)
    in_stall = [(d, late) for d, late in stats.late_log if stall_start - 1e-3 < d < stall_end]
    assert len(in_stall) >= 3
    assert all(d + late >= stall_end - 1e-4 for d, late in in_stall)
    assert stats.as_dict()["late_log_monotonic_s"] == [list(e) for e in stats.late_log]


def test_the_late_log_is_bounded_but_the_count_is_not():
    stats = TickStats()
    for k in range(LATE_LOG_MAX + 50):
        stats.record(0.002, due_s=float(k))
    assert stats.late_1ms == LATE_LOG_MAX + 50
    assert len(stats.late_log) == LATE_LOG_MAX
    assert stats.late_log[-1] == (float(LATE_LOG_MAX - 1), 0.002)


def test_on_time_ticks_are_counted_not_logged():
    stats = TickStats()
    for _ in range(100):
        stats.record(0.0002, due_s=1.0)
    assert (stats.ticks, stats.late_1ms, stats.late_log) == (100, 0, [])
    assert stats.max_late_s == 0.0002


def test_after_a_stall_the_overdue_ticks_are_handed_out_as_one_batch_each_one_recorded():
    clock = RealTimeClock(1e-3)
    clock.wait_for_tick(_no_input, lambda: None, max_ticks=10)
    time.sleep(0.0065)  # ticks 1..6 fall due meanwhile
    n = clock.wait_for_tick(_no_input, lambda: None, max_ticks=10)
    assert 6 <= n <= 10
    assert clock.stats.ticks == 1 + n
    # Each overdue tick counts on its own: the batch does not hide how late it ran.
    assert clock.stats.late_1ms >= 5
    # Back on schedule: the next tick is not yet due.
    assert clock.next_due > time.monotonic() - 1e-3


def test_a_batch_is_at_most_max_ticks_and_one_tick_comes_when_on_schedule():
    clock = RealTimeClock(1e-3)
    time.sleep(0.02)
    assert clock.wait_for_tick(_no_input, lambda: None, max_ticks=10) == 10
    assert clock.wait_for_tick(_no_input, lambda: None, max_ticks=10) == 10
    while clock.next_due < time.monotonic():  # drain the rest of the backlog
        clock.wait_for_tick(_no_input, lambda: None, max_ticks=10)
    # On schedule, ticks come one at a time (more only if this machine stalls meanwhile).
    batches = [clock.wait_for_tick(_no_input, lambda: None, max_ticks=10) for _ in range(20)]
    assert batches.count(1) >= 15
