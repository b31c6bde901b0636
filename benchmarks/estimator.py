"""Cost of the payload-state estimator's update, per control step and per kernel.

Run: ``.venv/bin/python benchmarks/estimator.py``. Goal (issue 15): median update cost at most
100 us on this machine. "Update" is the work of one control step at 250 Hz: take the readings
that arrived since the last step (ATTITUDE at 250 Hz, cable encoder at 100 Hz, position and
IMU at 50 Hz, ESC at 50 Hz), fuse up to the horizon, and propagate the estimate to the
instant the command applies, with its covariance; then the same without the covariance (the
flight's control path: the log's covariance is computed after the command has left). The
readings come from the in-process truth
of ``benchmarks/estimation_sim.py`` (a swinging step flight), replayed through the filter
once to warm up and once timed.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import estimation_sim as es  # noqa: E402
from quadpayload.bridge.estimation import EstimatorConfig, PayloadEstimator  # noqa: E402
from quadpayload.bridge.estimation import kernels as k  # noqa: E402
from quadpayload.sim.plant.model import hover  # noqa: E402


def _timed_replay(flight: es.Flight, with_covariance: bool = True) -> list[float]:
    """Per control step: the readings in, ``advance``, and the estimate the law gets; with
    ``with_covariance`` also its covariance at that instant (what the estimator log records,
    which the flight does after the command has left)."""
    est = PayloadEstimator(flight.plant, hover(flight.plant).u0, EstimatorConfig(motor_lag_s=0.02))
    ri = ei = ci = 0
    costs, cpu = [], []
    for tick in range(int(round(flight.t_s[-1] / 0.004)) + 1):
        now = tick * 0.004
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        while ri < len(flight.readings) and flight.readings[ri][0] <= now + 1e-9:
            est.add(flight.readings[ri][1])
            ri += 1
        while ei < len(flight.esc) and flight.esc[ei][0] <= now + 1e-9:
            est.rotor_speeds_measured(flight.esc[ei][1], flight.esc[ei][2])
            ei += 1
        while ci < len(flight.commands) and flight.commands[ci][0] <= now + 1e-9:
            est.command(*flight.commands[ci])
            ci += 1
        est.advance(now)
        if est.initialized:
            est.estimate(now, with_covariance=with_covariance)
            costs.append((time.perf_counter_ns() - t0) * 1e-3)
            cpu.append((time.thread_time_ns() - c0) * 1e-3)
    return costs, cpu


def _median_us(fn, repeat: int = 2000) -> float:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return statistics.median(samples) / 1e3


def main() -> None:
    flight = es.fly(duration_s=6.0, seed=1)
    _timed_replay(flight)  # compile and warm up
    costs, cpu = _timed_replay(flight)
    print(f"update per control step (250 Hz, {len(costs)} steps): median "
          f"{statistics.median(costs):.1f} us, p90 {np.percentile(costs, 90):.1f} us, "
          f"p99 {np.percentile(costs, 99):.1f} us wall  (goal: median <= 100 us)")  # fmt: skip
    # The thread's CPU time leaves out the time other processes had the CPU (this machine is
    # shared): what the update itself costs.
    print(
        f"  CPU time of the update: median {statistics.median(cpu):.1f} us, "
        f"p99 {np.percentile(cpu, 99):.1f} us; load average {os.getloadavg()[0]:.1f}"
    )

    _, cpu_law = _timed_replay(flight, with_covariance=False)
    print(
        f"  the flight's control path (the state for the law, no covariance; the log's "
        f"covariance follows the command): CPU median {statistics.median(cpu_law):.1f} us, "
        f"p99 {np.percentile(cpu_law, 99):.1f} us"
    )

    plant = flight.plant
    h = hover(plant)
    x, P, A = h.x0.copy(), np.eye(16) * 1e-4, np.zeros((16, 16))
    q = np.ones(8) * 0.05
    mixer, params = plant.mixer, plant.params
    relin = _median_us(lambda: k.predict(x, P, A, h.u0, mixer, params, q, 0.004, True))
    reuse = _median_us(lambda: k.predict(x, P, A, h.u0, mixer, params, q, 0.004, False))
    print(f"  predict 4 ms: relinearized {relin:.1f} us, Jacobian reused {reuse:.1f} us")
    for name, kinds, std in (("attitude + rates", es.KINDS["attitude"], np.full(6, 0.01)),
                             ("cable", es.KINDS["cable"], np.full(2, 0.004)),
                             ("accelerometer", es.KINDS["imu"], np.full(3, 0.3))):  # fmt: skip
        z = np.empty(std.size)
        k.measure_stack(kinds, x, h.u0, mixer, params, z)
        y, nis = np.empty(std.size), np.empty(1)
        cost = _median_us(lambda kinds=kinds, z=z, std=std, y=y, nis=nis: k.update(
            kinds, z, std, x.copy(), P.copy(), h.u0, mixer, params, 1e9, y, nis))  # fmt: skip
        print(f"  update {name}: {cost:.1f} us")


if __name__ == "__main__":
    main()
