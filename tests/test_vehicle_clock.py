"""Real-time pacing: how late each physics tick starts, and when the late ones were due."""

from __future__ import annotations

import socket

import pytest
from numba.core.registry import CPUDispatcher

import quadpayload.sim.plant._dynamics_generated
import quadpayload.sim.plant.cable_kernels
import quadpayload.sim.plant.kernels
from quadpayload.sim.vehicle.clock import LATE_LOG_MAX, RealTimeClock, TickStats
from quadpayload.sim.vehicle.flight_controller import Spawn
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime


class FakeMonotonic:
    """A wall clock that moves only when the loop waits (by the time it asked to wait) or
    when the test stalls it: the scheduler of a loaded machine plays no part."""

    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s

    def wait(self, timeout_s: float) -> None:
        self.t_s += max(timeout_s, 0.0)

    def stall(self, duration_s: float) -> None:
        self.t_s += duration_s


def _clock() -> tuple[RealTimeClock, FakeMonotonic]:
    wall = FakeMonotonic()
    return RealTimeClock(1e-3, monotonic=wall), wall


def test_a_stall_makes_the_ticks_due_during_it_late_and_logs_when_they_were_due():
    clock, wall = _clock()
    for _ in range(5):
        assert clock.wait_for_tick(wall.wait, lambda: None) == 1
    first_due = clock.next_due  # of tick 5: it and the next ones run after the stall
    wall.stall(0.0065)  # the process is held up: tick 5 runs 5.5 ms late, 6 4.5 ms, ...
    for _ in range(10):
        clock.wait_for_tick(wall.wait, lambda: None)
    stats = clock.stats
    assert stats.ticks == 15
    # Ticks 5..9 run 5.5 .. 1.5 ms late (each > 1 ms: logged with its due time); tick 10 is
    # 0.5 ms late (counted in the total, not logged); the rest are on time.
    assert stats.late_1ms == 5 and len(stats.late_log) == 5
    assert [due for due, _ in stats.late_log] == pytest.approx(
        [first_due + j * 1e-3 for j in range(5)], abs=1e-12
    )
    assert [late for _, late in stats.late_log] == pytest.approx(
        [5.5e-3 - j * 1e-3 for j in range(5)], abs=1e-12
    )
    assert stats.max_late_s == pytest.approx(5.5e-3)
    assert stats.total_late_s == pytest.approx(sum(5.5e-3 - j * 1e-3 for j in range(6)))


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
    clock, wall = _clock()
    assert clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10) == 1
    wall.stall(0.0065)  # ticks 1..6 fall due meanwhile
    n = clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10)
    assert n == 6
    assert clock.stats.ticks == 7
    # Each overdue tick counts on its own: the batch does not hide how late it ran
    # (ticks 1..5 are 5.5 .. 1.5 ms late, tick 6 0.5 ms).
    assert clock.stats.late_1ms == 5
    # Back on schedule: the next tick is due in the future.
    assert clock.next_due > wall()
    assert clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10) == 1


def test_a_batch_is_at_most_max_ticks_and_one_tick_comes_when_on_schedule():
    clock, wall = _clock()
    wall.stall(0.0205)  # ticks 0..20 overdue
    assert clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10) == 10
    assert clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10) == 10
    assert clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10) == 1  # tick 20
    batches = [clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10) for _ in range(20)]
    assert batches == [1] * 20
    assert clock.stats.ticks == 41


def test_a_stall_longer_than_the_backlog_limit_restarts_the_schedule():
    clock, wall = _clock()
    clock.wait_for_tick(wall.wait, lambda: None)
    wall.stall(2.0)  # the process was stopped (SIGSTOP) for 2 s
    assert clock.wait_for_tick(wall.wait, lambda: None, max_ticks=10) == 1
    assert clock.next_due == pytest.approx(wall() + 1e-3)


def test_input_is_served_after_every_wait_until_the_tick_is_due():
    clock, wall = _clock()
    clock.wait_for_tick(wall.wait, lambda: None)  # tick 0, due at once
    served: list[float] = []
    # input wakes the wait every 0.4 ms: served at +0.4 and +0.8 ms, then the tick at +1 ms
    n = clock.wait_for_tick(lambda s: wall.wait(min(s, 4e-4)), lambda: served.append(wall()))
    assert n == 1 and served == pytest.approx([100.0004, 100.0008, 100.001], abs=1e-12)
    assert clock.stats.late_1ms == 0 and clock.stats.max_late_s == 0.0


def _kernel_signatures() -> dict[str, int]:
    out = {}
    for module in (
        quadpayload.sim.plant.kernels,
        quadpayload.sim.plant.cable_kernels,
        quadpayload.sim.plant._dynamics_generated,
    ):
        for name, obj in vars(module).items():
            if isinstance(obj, CPUDispatcher):
                out[f"{module.__name__}.{name}"] = len(obj.signatures)
    return out


@pytest.mark.parametrize("spawn", ["hover", "landed"])
def test_the_first_ticks_load_no_compiled_kernel_start_up_did_not(spawn):
    """A kernel loaded on the first tick costs tens of ms: every tick due meanwhile is late."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        rt = VehicleRuntime(
            VehicleConfig(
                links=(f"udpout:127.0.0.1:{sink.getsockname()[1]}",), spawn=Spawn(kind=spawn)
            )
        )
        try:
            before = _kernel_signatures()
            rt._emit_telemetry()
            for _ in range(8):
                rt._advance(1)
                rt._emit_telemetry()
            rt._advance(4)  # a lockstep period / a catch-up batch
            rt.snapshot()
            rt.fc.motor_command([0.5] * 4, rt.now_s)
            assert _kernel_signatures() == before
        finally:
            rt.close()
