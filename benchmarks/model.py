"""Speed of the plant model: one q'' evaluation, and 10 simulated seconds of 1 kHz RK4.

Run: ``.venv/bin/python benchmarks/model.py``. Goals (issue 2): median q'' evaluation at most
10 us; 10 s at 1 kHz at most 0.5 s wall.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import Plant, accelerations, hover
from quadpayload.sim.plant.state import RATES


def _median_us(fn, repeat: int = 20000) -> float:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return statistics.median(samples) / 1e3


def main() -> None:
    plant = Plant.from_airframe(Airframe.paper())
    h = hover(plant)
    rng = np.random.default_rng(0)
    x = h.x0.copy()
    x[RATES] = rng.uniform(-1, 1, 8)
    omega = h.u0 + rng.uniform(-50, 50, 4)
    ext = np.zeros(3)

    t0 = time.perf_counter()
    accelerations(plant, x, omega)
    Integrator(plant, h.x0).step(h.u0, 1)
    print(f"first call (numba compile or cache load): {time.perf_counter() - t0:.2f} s")

    wrench, qdd = np.empty(6), np.empty(8)
    M11, M22 = np.empty((5, 5)), np.empty((3, 3))
    dx = np.empty(16)

    def kernel_call():
        kernels.derivative(x, omega, plant.mixer, ext, plant.params, dx, wrench, qdd, M11, M22)

    print(f"q'' via compiled kernel (from Python): median {_median_us(kernel_call):.2f} us")
    print(
        f"q'' via quadpayload.sim.plant.model.accelerations (validated API): median "
        f"{_median_us(lambda: accelerations(plant, x, omega)):.2f} us"
    )

    walls = []
    for _ in range(7):
        integ = Integrator(plant, x)
        t0 = time.perf_counter()
        integ.step(omega, 10_000)
        walls.append(time.perf_counter() - t0)
    print(f"10 s simulated at 1 kHz RK4, one call: median {statistics.median(walls) * 1e3:.1f} ms")

    walls = []
    for _ in range(5):
        integ = Integrator(plant, x)
        t0 = time.perf_counter()
        for _ in range(10_000):
            integ.step(omega, 1)
        walls.append(time.perf_counter() - t0)
    print(
        f"10 s simulated at 1 kHz RK4, one Python call per step: median "
        f"{statistics.median(walls) * 1e3:.1f} ms"
    )

    per_step = statistics.median(walls) / 10_000 * 1e6
    print(f"  => {per_step:.2f} us per physics step including Python call overhead")


if __name__ == "__main__":
    main()
