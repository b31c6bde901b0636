"""Cost per physics step of the hybrid cable model against the taut-only integrator.

Prints CPU time (process time, ns) per physics step, best of several interleaved repetitions
(the machine is shared: process time and the best run are the least disturbed), for the taut
phase at hover (the speed goal: at most 30 %
more than :class:`quadpayload.sim.plant.integrate.Integrator`), with ``n_steps`` per call of 1000
(bulk) and 1 (a 1 kHz lockstep caller, Python call overhead included), with energy bookkeeping, and
for the slack phase (landed; payload falling). Then the peak swing angle at lift-off for a
collective-only climb from the ground (docs/ground.md).

Run: ``.venv/bin/python benchmarks/hybrid.py [--quick]``
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.hybrid import BodyState, HybridIntegrator
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import Plant, hover


def per_step_ns(make, omegas, n_steps: int, calls: int) -> float:
    """CPU ns per physics step; the command cycles through ``omegas`` call by call."""
    integ = make()
    integ.step(omegas[0], 1)  # compile / warm up
    t0 = time.process_time()
    for k in range(calls):
        integ.step(omegas[k % len(omegas)], n_steps)
    return (time.process_time() - t0) / (n_steps * calls) * 1e9


def compare(cases: dict, omegas, n_steps: int, calls: int, repeats: int) -> dict:
    best = dict.fromkeys(cases, math.inf)
    for _ in range(repeats):
        for name, make in cases.items():
            best[name] = min(best[name], per_step_ns(make, omegas, n_steps, calls))
    return best


def print_relative(best: dict) -> None:
    """Each hybrid case against the taut-only case listed just before it."""
    ref = None
    for name, ns in best.items():
        if name.startswith("taut-only"):
            ref = ns
        print(f"  {name:36s} {ns:8.0f}  ({ns / ref - 1.0:+6.1%})")


def climb_swing_deg(plant: Plant, offset_m: float, climb_m_s: float) -> float:
    """Peak cable angle from the vertical in the 3 s after lift-off, collective-only climb."""
    s = HybridIntegrator.on_ground(plant, payload_offset_m=(offset_m, 0.0))
    kf = float(np.sum(plant.airframe.kf))
    m, g = plant.airframe.total_mass_kg, plant.airframe.gravity_m_s2
    z_ref = float(s.quad_position_m[2])
    lift_t, peak = None, 0.0
    for _ in range(3000):
        z_ref += climb_m_s * 0.004
        q, v = s.quad_position_m, s.quad_velocity_m_s
        thrust = m * (g + 4.0 * (z_ref - q[2]) + 3.0 * (climb_m_s - v[2]))
        s.step(np.full(4, math.sqrt(max(thrust, 0.0) / kf)), 4)
        if lift_t is None and not s.payload_on_ground:
            lift_t = s.t_s
        if lift_t is not None:
            peak = max(peak, s.swing_angle_rad)
            if s.t_s > lift_t + 3.0:
                break
    return math.degrees(peak)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    repeats = 3 if args.quick else 15
    plant = Plant.from_airframe(Airframe.paper())
    h = hover(plant, position_m=(0.0, 0.0, 2.0))

    lag = 0.02
    taut = {
        "taut-only Integrator": lambda: Integrator(plant, h.x0),
        "HybridIntegrator": lambda: HybridIntegrator(plant, h.x0),
        "HybridIntegrator track_work": lambda: HybridIntegrator(plant, h.x0, track_work=True),
        "taut-only, motor lag 20 ms": lambda: Integrator(plant, h.x0, motor_lag_s=lag),
        "HybridIntegrator, motor lag 20 ms": lambda: HybridIntegrator(plant, h.x0, motor_lag_s=lag),
    }
    steady = [h.u0]
    changing = [h.u0 * 1.001, h.u0 * 0.999]  # a new command every call, as a controller does
    for label, omegas, n_steps, calls in (
        ("steady hover command", steady, 1000, 50),
        ("steady hover command", steady, 1, 20000),
        ("new command every call (250 Hz control)", changing, 4, 5000),
    ):
        print(
            f"taut phase, {label}, n_steps={n_steps} per call "
            f"(CPU ns per physics step, best of {repeats}):"
        )
        print_relative(compare(taut, omegas, n_steps, calls, repeats))

    print("slack phase, n_steps=100 per call (ns per physics step):")
    landed = {"slack, landed, rotors idle": lambda: HybridIntegrator.on_ground(plant)}
    falling = {
        # Both bodies in free fall, 0.1 m apart: the cable stays slack.
        "slack, both falling": lambda: HybridIntegrator.from_bodies(
            plant, BodyState((0.0, 0.0, 1e4), payload_position_m=(0.0, 0.0, 1e4 - 0.1))
        )
    }
    for cases, omega in ((landed, np.full(4, 100.0)), (falling, np.zeros(4))):
        for name, ns in compare(cases, [omega], 100, 20, repeats).items():
            print(f"  {name:36s} {ns:8.0f}")

    print("peak swing within 3 s of lift-off, collective-only climb from the ground (deg):")
    speeds = "".join(f"{v:>8.1f} m/s" for v in (0.2, 0.5, 1.0))
    print(f"  offset m  {speeds}   asin(offset/Lr)")
    lr = plant.airframe.cable_length_m
    for off in (0.0, 0.05, 0.1, 0.2):
        row = [climb_swing_deg(plant, off, v) for v in (0.2, 0.5, 1.0)]
        bound = math.degrees(math.asin(off / lr))
        print(f"  {off:8.2f}  " + "".join(f"{r:12.2f}" for r in row) + f"   {bound:12.2f}")


if __name__ == "__main__":
    main()
