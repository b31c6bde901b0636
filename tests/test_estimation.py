"""The payload-state estimator in process: a simulated truth with noisy, late sensors.

The oracle is the truth of ``benchmarks/estimation_sim.py`` (the plant integrated under the
vehicle's hover controller, its sensors computed by the vehicle's own telemetry functions):
every figure is the estimate's error against it. Each fault is injected into the readings and
the reaction asserted: refused or dropped and counted, covariance grown, the health reason.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from benchmarks import estimation_sim as es
from quadpayload.bridge.estimation import (
    CABLE,
    EstimatorConfig,
    EstimatorConfigError,
    EstimatorError,
    PayloadEstimator,
    Reading,
)
from quadpayload.bridge.estimation import kernels as k
from quadpayload.bridge.estimation.rotors import RotorSpeeds
from quadpayload.firmware_params import Airframe
from quadpayload.sim.plant.model import Plant, accelerations, hover, linearize
from quadpayload.sim.plant.state import (
    ALPHA,
    CABLE_ANGLES,
    CABLE_RATES,
    EULER_ANGLES,
    PAYLOAD_POSITION,
)

PLANT = Plant.from_airframe(Airframe.paper())
HOVER = hover(PLANT)
CONFIG = EstimatorConfig(motor_lag_s=0.02)


@pytest.fixture(scope="module")
def flight() -> es.Flight:
    return es.fly(duration_s=5.0, seed=3)


def _estimator(required=("position", "attitude", "cable"), **overrides) -> PayloadEstimator:
    cfg = dataclasses.replace(CONFIG, **overrides)
    return PayloadEstimator(PLANT, HOVER.u0, cfg, required=required)


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))


def _errors(r: es.Replay, after_s: float = 1.0) -> dict[str, float]:
    sel = r.t_s >= after_s
    e = (r.x_hat - r.x_true)[sel]
    return {
        "position_m": _rms(e[:, list(PAYLOAD_POSITION)]),
        "angle_rad": _rms(e[:, list(CABLE_ANGLES)]),
        "rate_rad_s": _rms(e[:, list(CABLE_RATES)]),
        "attitude_rad": _rms(e[:, list(EULER_ANGLES)]),
    }


# --------------------------------------------------------------------------- models
class TestModels:
    def test_dynamics_jacobian_is_the_symbolic_linearization_at_hover(self):
        A = np.zeros((16, 16))
        f0 = np.zeros(16)
        assert k.dynamics_jacobian(HOVER.x0, f0, HOVER.u0, PLANT.mixer, PLANT.params, A) == 0
        np.testing.assert_allclose(A, linearize(PLANT).A, atol=1e-4)

    @pytest.mark.parametrize("seed", range(5))
    def test_measurement_models_match_the_vehicle_telemetry(self, seed):
        rng = np.random.default_rng(seed)
        x = HOVER.x0 + rng.normal(0.0, 0.3, 16)
        omega = HOVER.u0 * (1.0 + rng.normal(0.0, 0.05, 4))
        qdd = accelerations(PLANT, x, omega)
        af = PLANT.airframe
        for name, kinds in es.KINDS.items():
            truth = es.truth_values(name, x, qdd, af.cable_length_m, af.gravity_m_s2)
            out = np.empty(truth.size)
            assert k.measure_stack(kinds, x, omega, PLANT.mixer, PLANT.params, out) == 0
            if name == "attitude":
                out[:3] = (out[:3] + math.pi) % (2 * math.pi) - math.pi
                truth[:3] = (truth[:3] + math.pi) % (2 * math.pi) - math.pi
            np.testing.assert_allclose(out, truth, atol=1e-12, err_msg=name)

    def test_rotor_lag_model_is_the_plant_integrators(self, flight):
        est = _estimator()
        es.replay(flight, est, use_esc=False)
        ts = np.arange(flight.t_s[-1] - 0.5, flight.t_s[-1] - 0.01, 0.001)
        err = [np.abs(est.rotors.speed(t) - flight.omega[int(round(t * 1000))]).max() for t in ts]
        assert max(err) < 1e-6

    def test_esc_sample_resets_the_lag_model(self):
        rotors = RotorSpeeds(np.full(4, 700.0), lag_s=0.05)
        rotors.command(0.0, np.full(4, 800.0))
        expected = 800.0 - 100.0 * math.exp(-0.02 / 0.05)
        assert rotors.speed(0.02)[0] == pytest.approx(expected)
        rotors.measured(0.01, np.full(4, 760.0))
        assert rotors.speed(0.02)[0] == pytest.approx(800.0 - 40.0 * math.exp(-0.01 / 0.05))


# ------------------------------------------------------------------------ accuracy
class TestAccuracy:
    def test_converges_and_tracks_the_swinging_payload(self, flight):
        est = _estimator()
        r = es.replay(flight, est)
        assert est.converged()
        err = _errors(r)
        assert err["position_m"] < 0.01
        assert err["angle_rad"] < math.radians(0.3)
        assert err["rate_rad_s"] < math.radians(2.0)
        assert err["attitude_rad"] < math.radians(0.1)
        swing = np.abs(r.x_true[:, ALPHA] - math.pi / 2).max()
        assert swing > math.radians(5.0), "the flight must swing the cable to test anything"
        assert est.counters.gated <= 0.002 * est.counters.received

    def test_estimate_is_consistent_nees(self, flight):
        r = es.replay(flight, _estimator())
        sel = r.t_s >= 1.0
        e = (r.x_hat - r.x_true)[sel]
        nees = np.array([v @ np.linalg.solve(P, v) for v, P in zip(e, r.P[sel], strict=True)])
        # Consistent or conservative: never claims more certainty than it has on average.
        assert np.mean(nees) < 16.0 * 1.5
        assert np.percentile(nees, 99) < 60.0

    def test_without_a_cable_sensor_the_swing_is_estimated_from_the_quad(self, flight):
        est = _estimator(required=("position", "attitude"))
        r = es.replay(flight, est, tamper=lambda rd: None if rd.sensor == "cable" else rd)
        err = _errors(r)
        # Observable through the quad's motion, far less precisely than with the encoder.
        assert err["angle_rad"] < math.radians(3.0)
        assert err["position_m"] < 0.03


# -------------------------------------------------------------------------- timing
class TestTime:
    def test_readings_later_than_the_horizon_are_rolled_back_and_fused(self, flight):
        def late(rd):
            if rd.sensor == "position":
                return dataclasses.replace(rd)  # delivered at its arrival time below
            return rd

        shifted = dataclasses.replace(flight, readings=sorted(
            [(a + (0.2 if rd.sensor == "position" else 0.0), rd) for a, rd in flight.readings],
            key=lambda e: e[0]))  # fmt: skip
        est = _estimator(max_fusion_delay_s=0.03)
        r = es.replay(shifted, est, tamper=late)
        assert est.counters.rollbacks > 0
        assert est.counters.late == 0
        assert est.sensors["position"].fused > 0.95 * est.sensors["position"].received
        assert _errors(r)["position_m"] < 0.015

    def test_readings_older_than_the_history_are_refused_as_late(self, flight):
        shifted = dataclasses.replace(flight, readings=sorted(
            [(a + (0.5 if rd.sensor == "cable" else 0.0), rd) for a, rd in flight.readings],
            key=lambda e: e[0]))  # fmt: skip
        est = _estimator(required=("position", "attitude"), max_fusion_delay_s=0.03)
        es.replay(shifted, est)
        cable = est.sensors["cable"]
        assert cable.late > 0.9 * cable.received
        assert est.counters.late == cable.late

    def test_clock_step_is_counted_and_hands_back(self, flight):
        est = _estimator()
        es.replay(dataclasses.replace(flight, t_s=flight.t_s[:2001]), est)
        assert est.health() is None
        est.advance(est.now_s + 3.0)
        assert est.counters.clock_steps == 1
        assert "clock step" in est.health()

    def test_reading_stamped_in_the_future_is_refused(self, flight):
        est = _estimator()
        es.replay(dataclasses.replace(flight, t_s=flight.t_s[:2001]), est)
        rd = Reading("cable", est.now_s + 1.0, (CABLE,), np.zeros(2), np.full(2, 0.004))
        assert est.add(rd) == "future"
        assert est.counters.future == 1

    def test_covariance_alone_is_the_estimates_grown_over_the_prediction(self, flight):
        est = _estimator()
        with pytest.raises(EstimatorError, match="not initialized"):
            est.covariance()
        es.replay(dataclasses.replace(flight, t_s=flight.t_s[:2001]), est)
        t = est.now_s + 0.02  # where a command applies, beyond the fusion horizon
        P = est.covariance(t)
        np.testing.assert_array_equal(P, est.estimate(t).P)
        fused = np.diag(est.P)[:16]
        assert np.all(np.diag(P) >= fused) and np.any(np.diag(P) > 1.01 * fused)
        assert est.covariance(est.t_s).shape == (16, 16)
        np.testing.assert_array_equal(est.covariance(est.t_s), est.P[:16, :16])


# --------------------------------------------------------------------------- faults
class TestFaults:
    def test_nonfinite_readings_are_refused_and_counted(self, flight):
        hits = []

        def nan(rd):
            if rd.sensor == "cable" and len(hits) < 20 and rd.t_s > 2.0:
                hits.append(rd)
                return dataclasses.replace(rd, z=np.array([math.nan, 0.0]))
            return rd

        est = _estimator()
        r = es.replay(flight, est, tamper=nan)
        assert len(hits) == 20
        assert est.counters.nonfinite == 20
        assert est.sensors["cable"].refused == 20
        assert np.all(np.isfinite(r.x_hat))

    def test_a_jump_is_gated_and_counted(self, flight):
        def jump(rd):
            if rd.sensor == "cable" and 2.0 < rd.t_s < 2.5:
                return dataclasses.replace(rd, z=rd.z + 0.2)
            return rd

        n_jump = sum(1 for _, rd in flight.readings if rd.sensor == "cable" and 2.0 < rd.t_s < 2.5)
        est = _estimator()
        r = es.replay(flight, est, tamper=jump)
        assert est.sensors["cable"].gated >= n_jump
        assert est.sensors["cable"].gated <= n_jump + 2
        assert _errors(r)["angle_rad"] < math.radians(0.5)

    def test_outlier_burst_every_outlier_counted(self, flight):
        rng = np.random.default_rng(7)
        bad = []

        def garbage(rd):
            if rd.sensor == "cable" and rd.t_s > 1.0 and rng.random() < 0.1:
                bad.append(rd)
                return dataclasses.replace(rd, z=rng.uniform(-math.pi, math.pi, 2))
            return rd

        est = _estimator()
        r = es.replay(flight, est, tamper=garbage)
        assert len(bad) > 30
        assert est.counters.outliers_dropped >= len(bad)
        assert est.counters.outliers_dropped <= len(bad) + 3
        assert _errors(r)["angle_rad"] < math.radians(0.5)

    def test_stale_sensor_grows_covariance_then_hands_back(self, flight):
        est = _estimator()
        silent_from = 3.0
        stds = []

        def silence(rd):
            return None if rd.sensor == "cable" and rd.t_s > silent_from else rd

        r = es.replay(flight, est, tamper=silence)
        for t0 in (2.5, 3.2, 3.4, 3.6):
            i = int(np.searchsorted(r.t_s, t0))
            stds.append(math.sqrt(r.P[i, ALPHA, ALPHA]))
        # the encoder's information gone, the angle's std grows with the process noise
        assert stds[1] > 1.3 * stds[0]
        assert stds[1] < stds[2] < stds[3]
        assert stds[3] > 1.6 * stds[0]
        reason = est.health()
        assert reason is not None and "cable" in reason

    def test_rejected_sensor_names_the_gate(self, flight):
        def offset(rd):
            if rd.sensor == "cable" and rd.t_s > 2.0:
                return dataclasses.replace(rd, z=rd.z + 0.3)
            return rd

        est = _estimator()
        es.replay(flight, est, tamper=offset)
        reason = est.health()
        assert reason is not None and "cable" in reason and "gated" in reason

    def test_invalid_and_out_of_range_readings_are_refused(self):
        est = _estimator()
        assert est.add(Reading("cable", 0.0, (CABLE,), np.zeros(2), np.full(2, 0.004),
                               valid=False)) == "invalid"  # fmt: skip
        assert est.add(Reading("cable", 0.0, (CABLE,), np.array([2.0, 0.0]),
                               np.full(2, 0.004))) == "out of range"  # fmt: skip
        assert est.counters.invalid == 1 and est.counters.out_of_range == 1

    def test_health_names_the_std_bound_crossed_and_a_nan_variance(self, flight):
        est = _estimator(required=("position", "attitude"))
        es.replay(dataclasses.replace(flight, t_s=flight.t_s[:1001]), est)
        assert est.health() is None
        good = est.P.copy()
        est.P[CABLE_ANGLES[1], CABLE_ANGLES[1]] = (1.5 * est.config.max_angle_std_rad) ** 2
        assert "cable angle std" in est.health()
        est.P = good.copy()
        est.P[PAYLOAD_POSITION[2], PAYLOAD_POSITION[2]] = math.nan
        assert "payload position std nan cm" in est.health()
        est.P = good
        assert est.health() is None


# --------------------------------------------------------------------- initialization
class TestInitialization:
    def test_waits_for_every_required_sensor_then_for_convergence(self, flight):
        est = _estimator()
        without_cable = dataclasses.replace(flight, readings=[
            (a, rd) for a, rd in flight.readings if rd.sensor != "cable"])  # fmt: skip
        es.replay(dataclasses.replace(without_cable, t_s=flight.t_s[:500]), est)
        assert not est.initialized
        assert not est.converged()

    def test_inconsistent_first_readings_do_not_initialize(self):
        est = _estimator(required=("position", "attitude"))
        att = es.truth_values("attitude", HOVER.x0, np.zeros(8), 0.5, 9.8)
        pos = es.truth_values("position", HOVER.x0, np.zeros(8), 0.5, 9.8)
        est.add(Reading("attitude", 0.0, es.KINDS["attitude"], att, np.full(6, 0.01)))
        est.add(Reading("position", 0.5, es.KINDS["position"], pos, np.full(6, 0.01)))
        est.advance(0.52)
        assert not est.initialized
        est.add(Reading("attitude", 0.5, es.KINDS["attitude"], att, np.full(6, 0.01)))
        est.advance(0.53)
        assert est.initialized
        assert not est.converged()

    def test_readings_noisier_than_configured_refuse_flight(self, flight):
        rng = np.random.default_rng(5)

        def noisy(rd):  # 5 cm of position noise where 1 cm is claimed
            if rd.sensor == "position":
                return dataclasses.replace(rd, z=rd.z + rng.normal(0.0, 0.05, rd.z.size))
            return rd

        est = _estimator()
        es.replay(dataclasses.replace(flight, t_s=flight.t_s[:1500]), est, tamper=noisy)
        reason = est.convergence()
        assert not est.converged()
        assert reason is not None and "position" in reason and "disagree" in reason

    def test_config_is_validated(self):
        with pytest.raises(EstimatorConfigError, match="gate_probability"):
            EstimatorConfig(gate_probability=1.5)
        with pytest.raises(EstimatorConfigError, match="history_s"):
            EstimatorConfig(history_s=-1.0)
