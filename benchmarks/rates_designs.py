"""Motor-level vs rates designs: norms, poles, margins and the paper's step, in one table.

For each design (mixed, h2, hinf, lqr) it synthesizes the motor-level gain (rotor speeds,
``designs/default.toml``) and the rates gain (body rates + thrust through PX4's rate loop,
``designs/rates.toml``, rotor lag 20 ms assumed), and flies the paper's step (payload
(-1, 1, 1) m) in-process on the nonlinear hybrid model at 250 Hz: the motor-level gain with
:func:`~quadpayload.bridge.analysis.closed_loop.simulate`, the rates gain through the
vehicle's own rate loop and allocator (:class:`~quadpayload.sim.vehicle.rate_loop.RateLoop`,
400 Hz, ideal gyro, no rotor lag, as ``quadpayload sim``). Prints a Markdown table.

    .venv/bin/python benchmarks/rates_designs.py
"""

from __future__ import annotations

import math
import time

import numpy as np

from quadpayload.bridge.analysis.closed_loop import SimConfig, simulate
from quadpayload.bridge.analysis.metrics import settling_time
from quadpayload.bridge.control.law import LawConfig, TrackingLaw
from quadpayload.bridge.control.rates_law import RatesLaw, rates_feedforward
from quadpayload.bridge.control.rates_synthesis import synthesize_rates
from quadpayload.bridge.control.reference import StepReference
from quadpayload.bridge.control.synthesis import synthesize
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe, RateLoopParams, read_params
from quadpayload.sim.plant.hybrid import HybridIntegrator
from quadpayload.sim.plant.model import Plant, accelerations, hover
from quadpayload.sim.plant.state import PAYLOAD_POSITION, Q_EULER_ANGLES
from quadpayload.sim.vehicle.rate_control import RatesSetpoint, body_rates_and_accel_frd
from quadpayload.sim.vehicle.rate_loop import RateLoop

START = (0.0, 0.0, 2.0)
TARGET = (-1.0, 1.0, 3.0)
STEP_AT_S, DURATION_S = 0.5, 10.5
BAND_M = 0.05 * math.sqrt(3)


def motor_step(plant: Plant, K: np.ndarray, omega_max: float) -> tuple[float, float]:
    law = TrackingLaw(K, LawConfig(omega_max_rad_s=omega_max))
    ref = StepReference(plant, target_m=TARGET, start_m=START, t_step_s=STEP_AT_S,
                        duration_s=DURATION_S)  # fmt: skip
    tr = simulate(plant, law, ref, SimConfig(duration_s=DURATION_S))
    t, p = np.asarray(tr.t_s), np.asarray(tr.position_m)
    err = np.linalg.norm(p - np.array(TARGET), axis=1)
    after = t >= STEP_AT_S
    return settling_time(t[after], err[after], BAND_M), float(err[-1])


def rates_step(plant: Plant, airframe: Airframe, rates: RateLoopParams, K: np.ndarray):
    h = hover(plant, START)
    it = HybridIntegrator(plant, h.x0.copy(), dt_s=1e-3, omega=h.u0)
    loop = RateLoop(airframe, rates)
    law = RatesLaw(K, rates.rate_max_rad_s)
    ref = StepReference(plant, target_m=TARGET, start_m=START, t_step_s=STEP_AT_S,
                        duration_s=DURATION_S)  # fmt: skip
    v0 = rates_feedforward(h.x0, h.u0, airframe, rates)
    law.engage(0.0, h.x0, h.x0, v0, v0)
    cmd, sp = h.u0.copy(), RatesSetpoint((0.0, 0.0, 0.0), float(v0[3]))
    t_s, err, k = [], [], 0
    while k * 1e-3 < DURATION_S - 1e-9:
        t, x = k * 1e-3, it.x
        if k % 4 == 0:  # the bridge's 250 Hz
            s = ref.sample(t)
            v = law.update(t, x, s.x_d, rates_feedforward(s.x_d, s.u_d, airframe, rates))
            sp = RatesSetpoint((float(v[0]), float(v[1]), float(v[2])), float(v[3]))
            t_s.append(t)
            err.append(float(np.linalg.norm(x[list(PAYLOAD_POSITION)] - np.array(TARGET))))
        if loop.due(t):
            qdd = accelerations(plant, x, it.omega)
            w, a = body_rates_and_accel_frd(x, qdd[Q_EULER_ANGLES])
            cmd = loop.step(t, w, a, sp)
        n = min(loop.ticks_to_next(t, 1e-3), 4 - k % 4)
        it.step(cmd, n)
        k += n
    t_s, err = np.array(t_s), np.array(err)
    after = t_s >= STEP_AT_S
    return settling_time(t_s[after], err[after], BAND_M), float(err[-1])


def main() -> None:
    airframe = Airframe.paper()
    plant = Plant.from_airframe(airframe)
    rates = RateLoopParams.from_params(read_params(DEFAULT_PARAMS_PATH).params)
    print("| design | plant | H2 | Hinf | slowest pole (1/s) | min 1+L (rates inputs) | "
          "step settling (s) | final error (cm) | synthesis (s) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for design in ("mixed", "h2", "hinf", "lqr"):
        t0 = time.perf_counter()
        motor = synthesize(design, airframe)
        tm = time.perf_counter() - t0
        st, fin = motor_step(plant, motor.K, airframe.omega_max_rad_s)
        print(
            f"| {design} | motors | {motor.achieved['h2']:.3g} | {motor.achieved['hinf']:.3g} "
            f"| {max(motor.poles.real):.3f} | - | {st:.2f} | {100 * fin:.2f} | {tm:.2f} |"
        )
        t0 = time.perf_counter()
        rd = synthesize_rates(design, airframe, rates)
        tr = time.perf_counter() - t0
        st, fin = rates_step(plant, airframe, rates, rd.result.K)
        c = rd.certificate
        worst = min(m["min_return_difference"] for m in c["margins"].values())
        print(
            f"| {design} | rates | {c['achieved']['h2']:.3g} | {c['achieved']['hinf']:.3g} "
            f"| {c['abscissa']:.3f} | {worst:.2f} | {st:.2f} | {100 * fin:.2f} | {tr:.2f} |"
        )


if __name__ == "__main__":
    main()
