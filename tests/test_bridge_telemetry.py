"""Telemetry -> paper state: frames, Euler rates, ages and refusals (real pymavlink encoding)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from quadpayload.bridge.flight import telemetry as tm
from quadpayload.sim.plant.state import ALPHA, BETA, DZP, PHI, PSI, THETA, YP
from quadpayload.sim.wire.dialect import quadpayload as mavlink2

P = np.diag([1.0, -1.0, -1.0])


def _wire(msg, src=1):
    """Encode with pymavlink and decode again, as the bridge would receive it."""
    sender = mavlink2.MAVLink(None, srcSystem=src, srcComponent=1)
    buf = msg.pack(sender)
    receiver = mavlink2.MAVLink(None)
    out = receiver.parse_buffer(buf)
    assert out is not None and len(out) == 1
    return out[0]


def _attitude(fields, time_boot_ms=0):
    return _wire(mavlink2.MAVLink_attitude_message(time_boot_ms, **fields))


def _random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    xs = []
    for _ in range(n):
        x = rng.normal(scale=0.5, size=16)
        x[ALPHA] = math.pi / 2 + rng.uniform(-0.6, 0.6)
        x[BETA] = rng.uniform(-0.6, 0.6)
        x[PHI], x[THETA], x[PSI] = (
            rng.uniform(-1.2, 1.2),
            rng.uniform(-1.2, 1.2),
            rng.uniform(-3, 3),
        )
        xs.append(x)
    return xs


class TestAttitude:
    def test_round_trip_through_pymavlink_encoding(self):
        for x in _random_states(200):
            msg = _attitude(tm.attitude_fields_from_state(x))
            got = tm.attitude_to_paper(msg)
            # float32 on the wire: relative precision ~6e-8, rates amplified by 1/cos(theta)
            np.testing.assert_allclose(got, x[PHI:], rtol=0, atol=2e-6)

    def test_euler_rates_match_rotation_kinematics(self):
        """Independent of W: body rates from R^T dR/dt of scipy rotations, angles flipped."""
        rng = np.random.default_rng(1)
        h = 1e-6
        for _ in range(50):
            eta = np.array([rng.uniform(-1, 1), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)])
            deta = rng.normal(size=3)

            def r_nwu_flu(t, eta=eta, deta=deta):
                phi, theta, psi = eta + t * deta
                return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()

            rdot = (r_nwu_flu(h) - r_nwu_flu(-h)) / (2 * h)
            skew = r_nwu_flu(0).T @ rdot
            omega_flu = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
            r_ned_frd = P @ r_nwu_flu(0) @ P
            yaw, pitch, roll = Rotation.from_matrix(r_ned_frd).as_euler("ZYX")
            omega_frd = P @ omega_flu
            fields = dict(
                roll=roll,
                pitch=pitch,
                yaw=yaw,
                rollspeed=omega_frd[0],
                pitchspeed=omega_frd[1],
                yawspeed=omega_frd[2],
            )
            got = tm.attitude_to_paper(fields)
            np.testing.assert_allclose(got[0::2], eta, atol=1e-9)
            np.testing.assert_allclose(got[1::2], deta, atol=1e-6)

    def test_nose_up_pitch_is_negative_theta(self):
        # MAVLink pitch > 0 is nose up (FRD, about body y pointing right); in FLU that is a
        # rotation about +y_left by a negative angle.
        got = tm.attitude_to_paper(
            _attitude(dict(roll=0, pitch=0.2, yaw=0.3, rollspeed=0, pitchspeed=0.5, yawspeed=0))
        )
        assert got[2] == pytest.approx(-0.2, abs=1e-7)
        assert got[3] == pytest.approx(-0.5, abs=1e-7)
        assert got[4] == pytest.approx(-0.3, abs=1e-7)

    def test_singular_pitch_is_refused(self):
        with pytest.raises(tm.TelemetryError, match="singular"):
            tm.attitude_to_paper(
                dict(roll=0, pitch=math.pi / 2, yaw=0, rollspeed=0, pitchspeed=0, yawspeed=0.1)
            )

    def test_nan_field_is_refused_and_named(self):
        with pytest.raises(tm.TelemetryError, match="pitchspeed"):
            tm.attitude_to_paper(
                _attitude(
                    dict(roll=0, pitch=0, yaw=0, rollspeed=0, pitchspeed=float("nan"), yawspeed=0)
                )
            )


class TestPayloadAndPosition:
    def test_payload_fields_flip_ned_to_nwu(self):
        x = _random_states(1, seed=3)[0]
        fields = tm.payload_fields_from_state(x)
        assert fields["y"] == -x[YP] and fields["vz"] == -x[DZP] and fields["alpha"] == x[ALPHA]
        np.testing.assert_allclose(tm.payload_to_paper(_payload(fields)), x[:PHI], atol=1e-6)

    def test_local_position_through_pymavlink(self):
        msg = _wire(mavlink2.MAVLink_local_position_ned_message(5, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3))
        pos, vel = tm.local_position_to_nwu(msg)
        np.testing.assert_allclose(pos, [1.0, -2.0, 3.0], atol=1e-7)
        np.testing.assert_allclose(vel, [0.1, -0.2, 0.3], atol=1e-7)

    def test_quad_sits_one_cable_length_above_a_hanging_payload(self):
        x = np.zeros(16)
        x[ALPHA] = math.pi / 2
        np.testing.assert_allclose(tm.quad_position_from_state(x, 0.5), [0, 0, 0.5], atol=1e-15)


def _payload(fields, src=1, time_usec=0):
    msg = mavlink2.MAVLink_payload_state_message(
        time_usec,
        fields["x"],
        fields["y"],
        fields["z"],
        fields["vx"],
        fields["vy"],
        fields["vz"],
        fields["alpha"],
        fields["beta"],
        fields["alpha_rate"],
        fields["beta_rate"],
        1.0,
        1,
    )
    return _wire(msg, src)


class TestTelemetryState:
    def _inputs(self, x):
        att = _attitude(tm.attitude_fields_from_state(x))
        pay = _payload(tm.payload_fields_from_state(x))
        return att, pay

    def test_state_from_newest_inputs(self):
        x = _random_states(1, seed=4)[0]
        ts = tm.TelemetryState(max_age_s=0.1)
        att, pay = self._inputs(x)
        assert ts.update(att, 1.00) and ts.update(pay, 1.01)
        np.testing.assert_allclose(ts.state(1.05), x, atol=2e-6)

    def test_missing_input_is_an_error_not_a_state(self):
        ts = tm.TelemetryState()
        ts.update(self._inputs(np.r_[np.zeros(6), math.pi / 2, np.zeros(9)])[0], 0.0)
        with pytest.raises(tm.MissingInputError, match="PAYLOAD_STATE"):
            ts.state(0.0)

    def test_stale_input_names_the_input_and_its_age(self):
        x = _random_states(1, seed=5)[0]
        ts = tm.TelemetryState(max_age_s=0.1)
        att, pay = self._inputs(x)
        ts.update(att, 1.0)
        ts.update(pay, 1.18)
        with pytest.raises(tm.StaleInputError) as info:
            ts.state(1.2)
        assert set(info.value.stale) == {"ATTITUDE"}
        assert info.value.stale["ATTITUDE"] == pytest.approx(0.2)
        assert "ATTITUDE 200 ms old" in str(info.value)

    def test_malformed_message_keeps_the_old_sample_ageing(self):
        x = _random_states(1, seed=6)[0]
        ts = tm.TelemetryState(max_age_s=0.1)
        att, pay = self._inputs(x)
        ts.update(att, 0.0)
        ts.update(pay, 0.0)
        bad = _payload({**tm.payload_fields_from_state(x), "z": float("inf")})
        assert not ts.update(bad, 0.09)
        assert ts.rejected == 1
        assert ts.ages(0.15)["PAYLOAD_STATE"] == pytest.approx(0.15)
        with pytest.raises(tm.StaleInputError):
            ts.state(0.15)

    def test_other_systems_and_other_messages_are_ignored(self):
        ts = tm.TelemetryState(system_id=1)
        assert not ts.update(_payload(tm.payload_fields_from_state(np.zeros(16)), src=2), 0.0)
        assert not ts.update(_wire(mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)), 0.0)
        assert ts.samples == {}
