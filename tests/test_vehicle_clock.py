"""Real-time pacing: how late each physics tick starts, and when the late ones were due."""

from __future__ import annotations

import socket
import time

import pytest
from numba.core.registry import CPUDispatcher

import quadpayload.sim.plant._dynamics_generated
import quadpayload.sim.plant.cable_kernels
import quadpayload.sim.plant.kernels
from quadpayload.sim.vehicle.clock import LATE_LOG_MAX, RealTimeClock, TickStats
from quadpayload.sim.vehicle.flight_controller import Spawn
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime


def _no_input(timeout_s: float) -> None:
    time.sleep(timeout_s)


def test_a_stall_makes_the_ticks_due_during_it_late_and_logs_when_they_were_due():
    clock = RealTimeClock(1e-3)
    for _ in range(5):
        clock.wait_for_tick(_no_input, lambda: None)
    first_due = clock.next_due  # of tick 5: it and the next ones run after the stall
    time.sleep(0.006)  # the process is held up for 6 ms
    stall_end = time.monotonic()
    for _ in range(10):
        clock.wait_for_tick(_no_input, lambda: None)
    stats = clock.stats
    assert stats.ticks == 15
    assert len(stats.late_log) == stats.late_1ms
    assert all(late_s > 1e-3 for _, late_s in stats.late_log)
    # Every tick due more than 1 ms before the stall ended is logged, with its due time.
    # (Others may be late too on a busy machine: they are not counted here.)
    overdue = [first_due + j * 1e-3 for j in range(10) if first_due + j * 1e-3 < stall_end - 1.1e-3]
    assert len(overdue) >= 4
    logged = [due for due, _ in stats.late_log]
    assert all(any(abs(d - due) < 1e-9 for d in logged) for due in overdue)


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
