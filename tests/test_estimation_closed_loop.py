"""The law flying on the estimate in process: the issue's degraded-encoder case.

The cable encoder's latency doubled (10 -> 20 ms) and 10 % of its samples replaced by garbage
while the mixed design flies the paper's 1 m step on the estimate; the oracle is the known
truth (benchmarks/estimation_sim.py).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from benchmarks import estimation_sim as es
from quadpayload.bridge.control.flight_designs import make_flight_law
from quadpayload.bridge.control.law import LawConfig
from quadpayload.bridge.control.reference import StepReference
from quadpayload.bridge.estimation import EstimatorConfig, PayloadEstimator
from quadpayload.bridge.flight.gains_cache import GainsCache
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.model import Plant, hover
from quadpayload.sim.plant.state import PAYLOAD_POSITION

STEP = np.array([-1.0, 1.0, 1.0])


@pytest.mark.slow
def test_doubled_encoder_latency_and_an_outlier_burst(tmp_path):
    af = Airframe.paper()
    plant = Plant.from_airframe(af)
    gains, _ = GainsCache(tmp_path).get("mixed", af)
    law = make_flight_law(gains, LawConfig(omega_max_rad_s=af.omega_max_rad_s), af)
    start = np.array([0.0, 0.0, 1.0])
    ref = StepReference(plant, target_m=tuple(start + STEP), start_m=tuple(start),
                        t_step_s=0.5, duration_s=10.0)  # fmt: skip
    sensors = tuple(dataclasses.replace(s, latency_s=2 * s.latency_s) if s.name == "cable"
                    else s for s in es.DEFAULT_SENSORS)  # fmt: skip
    rng = np.random.default_rng(11)
    bad = []

    def garbage(rd):
        if rd.sensor == "cable" and rng.random() < 0.1:
            bad.append(rd)
            return dataclasses.replace(rd, z=rng.uniform(-math.pi, math.pi, 2))
        return rd

    est = PayloadEstimator(plant, hover(plant).u0, EstimatorConfig(motor_lag_s=0.02))
    run = es.closed_loop(law, ref, 10.0, estimator=est, sensors=sensors, tamper=garbage)
    assert run.handback is None
    final = np.linalg.norm(run.x_true[-1, list(PAYLOAD_POSITION)] - (start + STEP))
    print(f"doubled latency + 10 % garbage: final {final * 100:.2f} cm, {len(bad)} outliers, "
          f"{est.counters.outliers_dropped} dropped")  # fmt: skip
    assert final <= 0.04
    assert len(bad) > 50
    # every garbage sample dropped (gated or out of range), and hardly anything else
    assert len(bad) <= est.counters.outliers_dropped <= len(bad) + 3
