"""The estimator learns the cable length and payload mass the airframe file does not know.

In-process flights (benchmarks/estimation_sim.py) whose physics flies another payload or
cable than the plant the estimator is given; the oracle is the known truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import estimation_sim as es
from quadpayload.bridge.estimation import EstimatorConfig, PayloadEstimator
from quadpayload.bridge.estimation import kernels as k
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.model import Plant, hover
from quadpayload.sim.plant.state import PAYLOAD_POSITION

PLANT = Plant.from_airframe(Airframe.paper())
L0 = PLANT.airframe.cable_length_m
M0 = PLANT.airframe.payload_mass_kg


def _fly(mass_scale: float, cable_scale: float, step_m=(0.6, -0.4, 0.3), config=None):
    flight = es.fly(duration_s=5.0, seed=3, mass_scale=mass_scale, cable_scale=cable_scale,
                    step_m=step_m)  # fmt: skip
    est = PayloadEstimator(PLANT, hover(PLANT).u0, config or EstimatorConfig(motor_lag_s=0.02))
    return est, es.replay(flight, est)


@pytest.mark.parametrize("mass_scale, cable_scale", [(0.5, 0.7), (1.5, 1.3), (1.0, 1.3)])
def test_a_swinging_step_teaches_the_cable_length_and_payload_mass(mass_scale, cable_scale):
    est, r = _fly(mass_scale, cable_scale)
    p = est.parameters()
    assert p["cable_length_m"] == pytest.approx(L0 * cable_scale, abs=0.01)
    assert p["payload_mass_kg"] == pytest.approx(M0 * mass_scale, abs=0.004)
    assert p["cable_length_std_m"] < 0.01
    # so the payload is placed where it hangs (the nominal length would put it 15 cm off)
    pos = list(PAYLOAD_POSITION)
    final = np.linalg.norm(r.x_hat[-1, pos] - r.x_true[-1, pos])
    assert final < 0.01
    assert est.converged()


def test_in_pure_hover_the_mass_is_learnt_the_cable_length_is_not():
    cfg = EstimatorConfig(motor_lag_s=0.02)
    est, r = _fly(1.5, 1.3, step_m=(0.0, 0.0, 0.0), config=cfg)
    p = est.parameters()
    # the hover thrust (ESC speeds against gravity) gives the mass
    assert p["payload_mass_kg"] == pytest.approx(1.5 * M0, abs=0.004)
    assert p["payload_mass_std_kg"] < 0.003
    # nothing swings: the length keeps (nearly) its prior uncertainty, and is honest about it
    prior = 0.15 * L0
    assert p["cable_length_std_m"] > 0.8 * prior
    assert abs(p["cable_length_m"] - 1.3 * L0) < 3 * p["cable_length_std_m"]
    # the payload height is as uncertain as the length, and its error is within that
    iz = PAYLOAD_POSITION[2]
    std_z = math.sqrt(r.P[-1, iz, iz])
    assert std_z > 0.8 * prior
    assert abs(r.x_hat[-1, iz] - r.x_true[-1, iz]) < 3 * std_z
    # convergence is judged given the parameters: hovering does not block the flight
    assert est.converged(), est.convergence()


def test_known_parameters_stay_fixed():
    cfg = EstimatorConfig(motor_lag_s=0.02, cable_length_std_m=0.0, payload_mass_std_kg=0.0)
    est, _ = _fly(1.0, 1.3, config=cfg)
    # (the update keeps every variance at least 1e-12: the known values move by nanometres)
    assert est.x[k.CABLE_LENGTH] == pytest.approx(L0, abs=1e-6)
    assert est.x[k.PAYLOAD_MASS] == pytest.approx(M0, abs=1e-6)
    assert est.P[k.CABLE_LENGTH, k.CABLE_LENGTH] <= 1e-12
