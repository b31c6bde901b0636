"""The estimator's wiring: MAVLink messages -> readings, the vehicle clock, the logs, scoring.

Messages are built by the vehicle's own telemetry builders and go through the dialect's real
encoding and decoding; the oracle is the state they were built from, through the estimator's
measurement models (themselves checked against the vehicle's code in test_estimation.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.estimation_sim import encoder_angles
from quadpayload.bridge.analysis import estimation_score as score
from quadpayload.bridge.estimation import Estimate, PayloadEstimator
from quadpayload.bridge.estimation import kernels as k
from quadpayload.bridge.flight import sensor_inputs as si
from quadpayload.bridge.flight.estimator_log import (
    SCORED_INDEX,
    EstimatorLog,
    EstimatorLogError,
    read_estimator_log,
)
from quadpayload.bridge.flight.state_estimate import EstimatedState, VehicleClock
from quadpayload.sim.plant.model import accelerations, hover
from quadpayload.sim.plant.state import ALPHA, BETA, PSI, STATE_NAMES, XP
from quadpayload.sim.vehicle import telemetry as tm
from quadpayload.sim.wire.dialect import mavlink as mav

NOISE = si.SensorNoise()


def _wire(msg):
    """The message as a receiver decodes it from the bytes on the wire."""
    link = mav.MAVLink(None, srcSystem=1, srcComponent=msg.get_srcComponent() or 1)
    data = msg.pack(link)
    return mav.MAVLink(None).parse_buffer(bytes(data))[0]


def _state(seed):
    rng = np.random.default_rng(seed)
    x = np.zeros(16)
    x[[0, 2, 4]] = rng.uniform(-2, 2, 3)
    x[[1, 3, 5]] = rng.uniform(-1, 1, 3)
    x[ALPHA] = math.pi / 2 + rng.uniform(-0.3, 0.3)
    x[BETA] = rng.uniform(-0.3, 0.3)
    x[[7, 9]] = rng.uniform(-1, 1, 2)
    x[[10, 12]] = rng.uniform(-0.4, 0.4, 2)
    x[PSI] = rng.uniform(-3, 3)
    x[[11, 13, 15]] = rng.uniform(-1, 1, 3)
    return x


def _snapshot(plant, x, omega):
    af = plant.airframe
    return tm.Snapshot(time_s=1.25, x=x, qdd=accelerations(plant, x, omega),
                       u_px4=omega / af.omega_max_rad_s, cable_length_m=af.cable_length_m,
                       payload_mass_kg=af.payload_mass_kg,
                       gravity_m_s2=af.gravity_m_s2)  # fmt: skip


def _expected(plant, reading, x, omega):
    out = np.empty(reading.z.size)
    assert k.measure_stack(reading.kinds, x, omega, plant.mixer, plant.params, out) == 0
    return out


def _close(reading, expected, atol):
    got = reading.z.copy()
    if k.ATTITUDE in reading.kinds:
        at = 3 if reading.kinds[0] == k.QUAD_POS else 0
        i = [j for j in range(at, at + 3)]
        got[i] = (got[i] - expected[i] + math.pi) % (2 * math.pi) - math.pi + expected[i]
    np.testing.assert_allclose(got, expected, atol=atol)


class TestSensorInputs:
    @pytest.mark.parametrize("seed", range(4))
    def test_quad_telemetry_becomes_the_measurement_of_its_state(self, plant, seed):
        x = _state(seed)
        omega = hover(plant).u0 * (1 + 0.05 * np.random.default_rng(seed).normal(size=4))
        snap = _snapshot(plant, x, omega)
        for name in ("LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU",
                     "ODOMETRY"):  # fmt: skip
            msg = _wire(tm.BUILDERS[name](snap))
            out = si.CONVERTERS[name](msg, NOISE)
            for r in out if isinstance(out, list) else [out]:
                assert r.t_s == pytest.approx(1.25, abs=1e-3)
                # float32 on the wire: about 1e-7 relative (positions of metres, 1e-6 m).
                _close(r, _expected(plant, r, x, omega), atol=2e-5 if name != "ATTITUDE" else 1e-6)

    def test_cable_sensor_reading_and_its_validity(self, plant):
        x = _state(9)
        ax, ay = encoder_angles(x)
        cpr = 4096
        q = 2 * math.pi / cpr
        cx, cy = round(ax / q), round(ay / q)
        msg = mav.MAVLink_cable_sensor_message(2_000_000, cx * q, cy * q, cx, cy, cpr, 0, 1)
        sensor = si.MavlinkCableSensor(NOISE, system_id=1)
        wire = _wire_from(msg, component=158)
        r = sensor.from_message(wire)
        assert r.valid and r.t_s == 2.0
        np.testing.assert_allclose(r.z, _expected(plant, r, x, hover(plant).u0), atol=q)
        assert r.std[0] == pytest.approx(math.hypot(NOISE.cable_angle_rad, q / math.sqrt(12)))
        # From the autopilot's component: not the encoder's.
        assert sensor.from_message(_wire_from(msg, component=1)) is None
        invalid = mav.MAVLink_cable_sensor_message(2_000_000, cx * q, cy * q, cx, cy, cpr, 0, 0)
        assert not sensor.from_message(_wire_from(invalid, component=158)).valid
        corrupt = mav.MAVLink_cable_sensor_message(2_000_000, cx * q + 0.1, cy * q, cx, cy,
                                                   cpr, 0, 1)  # fmt: skip
        assert not sensor.from_message(_wire_from(corrupt, component=158)).valid
        assert si.NoCableSensor().from_message(wire) is None

    def test_esc_rpm_in_px4_order_becomes_model_order_rad_s(self, airframe):
        order = airframe.model_order
        rpm = [1000.0, 2000.0, 3000.0, 4000.0]
        omega = si.esc_speeds_rad_s({"rpm": rpm}, order)
        for model_i, px4_i in enumerate(order):
            assert omega[model_i] == pytest.approx(rpm[px4_i] * 2 * math.pi / 60)

    def test_malformed_message_is_counted_not_raised(self, plant):
        state = EstimatedState.build(plant, hover(plant).u0, (0, 1, 2, 3), "mavlink")

        class Broken:
            def get_type(self):
                return "ATTITUDE"

            def get_srcSystem(self):
                return 1

            def get_srcComponent(self):
                return 1

        state.on_message(Broken())
        assert state.malformed == 1


def _wire_from(msg, component):
    link = mav.MAVLink(None, srcSystem=1, srcComponent=component)
    return mav.MAVLink(None).parse_buffer(bytes(msg.pack(link)))[0]


class TestVehicleClock:
    def test_real_time_offset_gives_now_between_stamps(self):
        clock = VehicleClock(offset_s=100.0)
        clock.stamp(100.5)
        assert clock.now_s(0.502) == pytest.approx(100.502)
        assert clock.offset_holds

    def test_a_clock_that_does_not_run_with_ours_falls_back_to_the_newest_stamp(self):
        said = []
        clock = VehicleClock(offset_s=100.0, on_change=said.append)
        clock.stamp(107.0)  # lockstep ran ahead of the wall clock
        assert clock.now_s(0.5) == 107.0
        assert not clock.offset_holds and said
        clock.stamp(107.004)
        assert clock.now_s(0.5) == 107.004

    def test_lockstep_now_advances_every_tick_when_the_tick_message_repeats(self):
        # ATTITUDE from a 100 Hz estimate on 250 Hz ticks: the same stamp 2-3 ticks running.
        clock = VehicleClock(offset_s=None)
        nows = []
        for tick in range(60):
            t_vehicle = 0.004 * tick
            stamp = math.floor(t_vehicle / 0.01) * 0.01
            clock.stamp(stamp)
            nows.append(clock.now_s(0.0, stamp))
        steps = np.diff(nows[20:])
        assert np.all(steps > 0), "now must move on every tick"
        assert np.mean(steps) == pytest.approx(0.004, rel=0.1)

    def test_a_companion_stall_does_not_push_now_ahead_of_the_vehicle(self):
        # Real time, a holding offset: the companion stops reading for 70 ms, then takes the
        # 18 ticks that queued up at once. "Now" is the vehicle's time throughout: readings
        # then look as late as they are (the estimator's fusion horizon follows that), not
        # 70 ms later for the rest of the flight.
        offset, latency = 100.0, 0.0074  # vehicle minus companion; stamp to arrival
        clock = VehicleClock(offset_s=offset)
        companion = 0.0
        for tick in range(100):  # steady: a tick every 4 ms
            stamp = 0.004 * tick
            companion = stamp - offset + latency + 100.0
            clock.stamp(stamp + 100.0)
            clock.now_s(companion, stamp + 100.0)
        stall_end = companion + 0.070
        for tick in range(100, 118):  # the backlog, all read at the stall's end
            clock.stamp(0.004 * tick + 100.0)
            clock.now_s(stall_end, 0.004 * tick + 100.0)
        for tick in range(118, 200):  # steady again
            stamp = 0.004 * tick + 100.0
            companion = stamp - 100.0 - offset + latency + 100.0
            clock.stamp(stamp)
            now = clock.now_s(companion, stamp)
            assert now == pytest.approx(companion + offset, abs=1e-6)
        assert clock.offset_holds

    def test_a_stamp_far_ahead_is_not_believed(self):
        clock = VehicleClock()
        clock.stamp(1.0)
        clock.stamp(50.0)
        assert clock.newest_stamp_s == 1.0 and clock.jumps_ignored == 1


class TestLogsAndScore:
    def test_estimator_log_round_trip_and_score_against_a_known_truth(self, tmp_path, plant):
        est = PayloadEstimator(plant, hover(plant).u0)
        n = 50
        t = 10.0 + 0.004 * np.arange(n)
        x_true = np.tile(hover(plant).x0, (n, 1))
        x_true[:, XP] = np.linspace(0, 1, n)
        err = np.zeros(16)
        err[XP], err[ALPHA] = 0.02, 0.01
        P = np.diag(np.full(16, 1e-4))
        with _log(tmp_path) as log:
            for i in range(n):
                log.write(i * 0.004, Estimate(t[i], x_true[i] + err, P, t[i] - 0.01), est)
        data = read_estimator_log(tmp_path / "estimator.csv")
        np.testing.assert_allclose(data["xhat"], x_true + err, rtol=1e-8, atol=1e-9)
        idx = list(SCORED_INDEX)
        np.testing.assert_allclose(data["cov"][0], P[np.ix_(idx, idx)])
        truth = score.Truth(t, x_true, "HIL_STATE_QUATERNION")
        m = score.estimation_metrics(data, truth)
        assert m["payload_position_rms_m"] == pytest.approx(0.02, rel=1e-6)
        assert m["cable_angle_rms_rad"] == pytest.approx(0.01 / math.sqrt(2), rel=1e-6)
        assert m["attitude_rms_rad"] == pytest.approx(0.0, abs=1e-9)
        # NEES = (0.02^2 + 0.01^2) / 1e-4 = 5, inside the 10-dof band [3.25, 20.5].
        assert m["nees_mean"] == pytest.approx(5.0, rel=1e-6)
        assert m["nees_in_band_fraction"] == 1.0
        assert m["nees_components"] == [STATE_NAMES[i] for i in idx]

    def test_broken_estimator_log_is_a_clear_error(self, tmp_path):
        (tmp_path / "estimator.csv").write_text("t_s,foo\n1,2\n")
        with pytest.raises(EstimatorLogError, match="unexpected header"):
            read_estimator_log(tmp_path / "estimator.csv")

    def test_truth_log_without_payload_state_is_a_clear_error(self, tmp_path):
        (tmp_path / "v.tlog").write_bytes(b"")
        with pytest.raises(score.TruthError, match="no PAYLOAD_STATE"):
            score.read_truth(tmp_path / "v.tlog")
        with pytest.raises(score.TruthError, match="no such file"):
            score.read_truth(tmp_path / "missing.tlog")


def _log(tmp_path):
    import contextlib

    @contextlib.contextmanager
    def opened():
        log = EstimatorLog(tmp_path / "estimator.csv")
        try:
            yield log
        finally:
            log.close()

    return opened()
