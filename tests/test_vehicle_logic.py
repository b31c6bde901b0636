"""Flight-controller logic, hold controller and parameter server without sockets."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, ParamType, read_params
from quadpayload.sim.plant.integrate import Integrator
from quadpayload.sim.plant.model import hover
from quadpayload.sim.plant.state import ALPHA, BETA, DALPHA, DBETA, PSI, XP, YP, ZP
from quadpayload.sim.vehicle.flight_controller import FlightController, Mode, Spawn
from quadpayload.sim.vehicle.hold import HoldController, design_hold_gain, rotate_state_yaw
from quadpayload.sim.vehicle.param_server import (
    ParamRefused,
    ParamServer,
    decode_bytewise,
    encode_bytewise,
)
from quadpayload.sim.wire.dialect import mavlink as qp


@pytest.fixture()
def fc(plant, airframe):
    x = hover(plant, (0, 0, 2)).x0
    params = read_params(DEFAULT_PARAMS_PATH).params
    return FlightController(
        design_hold_gain(plant),
        airframe.omega_max_rad_s,
        airframe.model_order,
        params,
        x,
        Spawn(kind="hover"),
    ), x


class TestHold:
    def test_closed_loop_is_stable(self, plant):
        assert np.all(design_hold_gain(plant).closed_loop_eigs.real < 0)

    @pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5, 3.1])
    def test_returns_the_payload_to_the_setpoint_at_any_heading(self, plant, airframe, yaw):
        x0 = hover(plant, (0, 0, 2)).x0.copy()
        x0[PSI] = yaw
        x0[XP] += 0.5
        x0[YP] -= 0.3
        x0[ZP] += 0.3
        x0[DALPHA] = 0.5
        ctl = HoldController(
            design_hold_gain(plant), airframe.omega_max_rad_s, np.array([0.0, 0.0, 2.0]), yaw
        )
        integ = Integrator(plant, x0)
        for _ in range(2500):  # 10 s at 250 Hz
            integ.step(ctl.command(integ.x, 4e-3), 4)
        x = integ.x
        assert (x[XP], x[YP], x[ZP]) == pytest.approx((0.0, 0.0, 2.0), abs=0.03)
        assert x[PSI] == pytest.approx(yaw, abs=1e-2)

    def test_yaw_rotation_preserves_the_quads_position_relative_to_the_payload(self):
        x = np.zeros(16)
        x[ALPHA], x[BETA], x[DALPHA], x[DBETA] = 1.3, 0.2, 0.4, -0.3
        xr = rotate_state_yaw(x, 0.7)
        from quadpayload.sim.vehicle.telemetry import cable_direction

        c, s = math.cos(0.7), math.sin(0.7)
        rz = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
        assert cable_direction(xr[ALPHA], xr[BETA]) == pytest.approx(
            rz @ cable_direction(x[ALPHA], x[BETA])
        )


class TestFlightController:
    def test_spawns_armed_in_hold(self, fc):
        f, _ = fc
        assert f.armed and f.mode is Mode.HOLD
        assert f.custom_mode == (4 << 16) | (3 << 24)

    def test_offboard_needs_a_stream_over_2_hz_for_1_s(self, fc):
        f, x = fc
        for k in range(8):  # 10 Hz for 0.7 s
            f.motor_command(np.full(4, 0.7), 0.1 * k)
        assert f.set_mode(Mode.OFFBOARD, x, 0.75) == qp.MAV_RESULT_TEMPORARILY_REJECTED
        for k in range(8, 12):
            f.motor_command(np.full(4, 0.7), 0.1 * k)
        assert f.set_mode(Mode.OFFBOARD, x, 1.12) == qp.MAV_RESULT_ACCEPTED

    @pytest.mark.parametrize("bad", [math.nan, math.inf, -0.01, 1.01])
    def test_a_bad_value_refuses_the_whole_command(self, fc, bad):
        f, x = fc
        for k in range(12):
            f.motor_command(np.full(4, 0.7), 0.1 * k)
        f.set_mode(Mode.OFFBOARD, x, 1.15)
        u = np.array([0.7, 0.7, bad, 0.7])
        assert not f.motor_command(u, 1.2)
        assert f.refused_motor_commands == 1
        assert np.all(np.isfinite(f.rotor_command(x, 1e-3)))
        assert f.rotor_command(x, 1e-3) == pytest.approx(np.full(4, 700.0))

    def test_px4_motor_n_drives_the_model_rotor_mapped_to_it(self, fc, airframe):
        f, x = fc
        for k in range(12):
            f.motor_command(np.array([0.1, 0.2, 0.3, 0.4]), 0.1 * k)
        f.set_mode(Mode.OFFBOARD, x, 1.15)
        omega = f.rotor_command(x, 1e-3)
        for i, n in enumerate(airframe.model_order):
            assert omega[i] == pytest.approx((0.1 * (n + 1)) * airframe.omega_max_rad_s)


class TestParamServer:
    @staticmethod
    def _is_signalling_nan_pattern(value: int) -> bool:
        bits = value & 0xFFFFFFFF
        return (bits >> 23) & 0xFF == 0xFF and bits & 0x7FFFFF and not bits & 0x400000

    @given(st.integers(-(2**31), 2**31 - 1))
    def test_bytewise_integers_round_trip(self, value):
        # A Python float cannot hold a float32 signalling NaN (it is quieted on conversion),
        # so those bit patterns (|value| in 4194305..8388607 negative, 2139095041..2143289343)
        # cannot travel byte-wise through pymavlink; no schema default lies there.
        if self._is_signalling_nan_pattern(value):
            return
        wire = encode_bytewise(value, ParamType.INT32)
        assert decode_bytewise(wire, ParamType.INT32) == value
        assert struct.pack("<f", wire) == struct.pack("<i", value)

    def test_write_back_is_atomic_and_reads_back(self, tmp_path):
        path = tmp_path / "vehicle.params"
        path.write_text(DEFAULT_PARAMS_PATH.read_text())
        changes = []
        server = ParamServer(read_params(path), path, on_change=lambda p, n: changes.append(n))
        server.set("QP_MASS_PAY", 0.08, int(ParamType.REAL32))
        assert changes == ["QP_MASS_PAY"]
        again = read_params(path)
        assert again.params["QP_MASS_PAY"] == pytest.approx(0.08)
        # Comments survive; nothing else changed.
        before = DEFAULT_PARAMS_PATH.read_text().splitlines()
        after = path.read_text().splitlines()
        diff = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
        assert len(diff) == 1 and "QP_MASS_PAY" in diff[0][1]
        assert not list(tmp_path.glob(".*.tmp"))

    def test_refusals_leave_the_value_and_say_why(self):
        server = ParamServer(read_params(DEFAULT_PARAMS_PATH))
        with pytest.raises(ParamRefused, match="range"):
            server.set("QP_CABLE_LEN", 100.0, int(ParamType.REAL32))
        with pytest.raises(ParamRefused, match="one of"):
            server.set("COM_OBL_RC_ACT", encode_bytewise(8, ParamType.INT32), int(ParamType.INT32))
        with pytest.raises(ParamRefused, match="does not exist"):
            server.set("NOPE", 1.0, int(ParamType.REAL32))
        assert server.params["QP_CABLE_LEN"] == pytest.approx(0.5)

    def test_physics_validation_refuses_an_airframe_that_cannot_hover(self, plant):
        from quadpayload.firmware_params import Airframe
        from quadpayload.sim.plant.model import Plant

        def validate(p):
            hover(Plant.from_airframe(Airframe.from_params(p)))

        server = ParamServer(read_params(DEFAULT_PARAMS_PATH), validate=validate)
        # 4 x 3 N of thrust cannot carry 2 kg.
        with pytest.raises(ParamRefused, match="hover"):
            server.set("QP_MASS_PAY", 2.0, int(ParamType.REAL32))
        assert server.params["QP_MASS_PAY"] == pytest.approx(0.05)
