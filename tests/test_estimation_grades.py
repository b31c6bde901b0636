"""The estimator on plain-GNSS-grade sensing with wind on the payload (the vehicle's harsh).

In process (benchmarks/estimation_sim.py): decimetre position, 10-bit encoder, 100 Hz
readings 20 ms late, a steady wind force on the payload the model does not have. The oracle
is the known truth: the filter must converge, stay healthy and consistent in the large, and
never diverge.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks import estimation_sim as es
from quadpayload.bridge.estimation import (
    EstimatorConfig,
    EstimatorConfigError,
    PayloadEstimator,
    Reading,
)
from quadpayload.sim.plant.model import hover
from quadpayload.sim.plant.state import CABLE_ANGLES, CABLE_RATES, PAYLOAD_POSITION

HARSH = (
    es.SensorSpec("position", 100.0, 0.02, (0.3,) * 3 + (0.1,) * 3),
    es.SensorSpec("attitude", 100.0, 0.02, (0.015,) * 3 + (0.008,) * 3),
    es.SensorSpec("cable", 100.0, 0.01, (0.005, 0.005)),
    es.SensorSpec("imu", 100.0, 0.02, (0.06,) * 3),
)


@pytest.fixture(scope="module")
def harsh_flight():
    # 0.036 N of drag on the 50 g payload, about the harsh breeze's mean (docs/vehicle.md)
    return es.fly(duration_s=8.0, seed=3, sensors=HARSH, cable_counts_per_rev=1024,
                  wind_n=(0.03, 0.02, 0.0))  # fmt: skip


def test_harsh_grade_converges_and_never_diverges(harsh_flight):
    est = PayloadEstimator(harsh_flight.plant, hover(harsh_flight.plant).u0,
                           EstimatorConfig.for_grade("harsh", motor_lag_s=0.02))  # fmt: skip
    r = es.replay(harsh_flight, est)
    assert est.converged(), est.convergence()
    assert est.health() is None
    pos = list(PAYLOAD_POSITION)
    e = (r.x_hat - r.x_true)[r.t_s > 1.0]
    assert np.all(np.isfinite(r.x_hat))
    # the decimetre position averaged down to centimetres, and honest about it
    err = np.linalg.norm(e[:, pos], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.10
    std = np.sqrt(np.diagonal(r.P[r.t_s > 1.0][:, pos][:, :, pos], axis1=1, axis2=2))
    assert np.all(std < 0.15)
    assert np.all(np.abs(e[:, pos]) < 4.0 * std)
    # the wind leans the cable the model hangs straight: a degree or so, no more
    assert np.sqrt(np.mean(e[:, list(CABLE_ANGLES)] ** 2)) < math.radians(2.0)
    assert np.sqrt(np.mean(e[:, list(CABLE_RATES)] ** 2)) < math.radians(6.0)
    assert est.counters.gated <= 0.01 * est.counters.received


def test_the_nominal_noise_on_harsh_sensing_refuses_flight(harsh_flight):
    # the RTK-grade defaults do not fit decimetre readings: never converged, so never flown
    est = PayloadEstimator(harsh_flight.plant, hover(harsh_flight.plant).u0,
                           EstimatorConfig(motor_lag_s=0.02))  # fmt: skip

    def as_configured(rd):
        # the bridge gives each reading the configured noise, not the truth's
        if rd.sensor != "position":
            return rd
        return Reading(rd.sensor, rd.t_s, rd.kinds, rd.z, np.array([0.01] * 3 + [0.03] * 3))

    es.replay(harsh_flight, est, tamper=as_configured)
    assert not est.converged()


def test_grades_are_named():
    assert EstimatorConfig.for_grade("nominal") == EstimatorConfig()
    assert EstimatorConfig.for_grade("harsh").sensor_noise.position_m == 0.3
    with pytest.raises(EstimatorConfigError, match="unknown sensing grade"):
        EstimatorConfig.for_grade("moderate")


def test_harsh_grade_estimates_the_winds_force_on_the_payload(harsh_flight):
    est = PayloadEstimator(harsh_flight.plant, hover(harsh_flight.plant).u0,
                           EstimatorConfig.for_grade("harsh", motor_lag_s=0.02))  # fmt: skip
    es.replay(harsh_flight, est)
    p = est.parameters()
    # from 0.05 N a priori to about a centimetre's worth of lean: 0.0125 N after 8 s
    err = np.abs(np.array(p["wind_force_n"]) - (0.03, 0.02, 0.0))
    assert np.all(err < 3.0 * np.array(p["wind_force_std_n"]))
    assert max(p["wind_force_std_n"]) < 0.015


def test_the_air_velocity_needs_the_drag_it_acts_through():
    assert EstimatorConfig.for_grade("harsh").air_velocity_std_m_s > 0
    with pytest.raises(EstimatorConfigError, match="needs the drag it acts through"):
        EstimatorConfig(air_velocity_std_m_s=1.0)  # still air's momentum drag: nothing to see
    with pytest.raises(EstimatorConfigError, match="air_velocity_std_m_s"):
        EstimatorConfig(air_velocity_std_m_s=-1.0)
