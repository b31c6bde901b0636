"""OFFBOARD over loopback UDP: PX4's entry condition, motor commands, refusals, failsafes."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest

from quadpayload.sim.vehicle.runtime import CATCH_UP_MAX_TICKS
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import (
    drain,
    recv,
    running_vehicle,
    send_motor,
    set_mode,
    stream_for_vehicle_time,
    stream_motors,
)

OFFBOARD = 6
HOLD_CUSTOM_MODE = (4 << 16) | (3 << 24)
LAND_CUSTOM_MODE = (4 << 16) | (6 << 24)
HOVER_U = [0.7, 0.7, 0.7, 0.7]
LOSS_T_S = 0.3


def _set_int(conn, name: bytes, value: int) -> None:
    wire = struct.unpack("<f", struct.pack("<i", value))[0]
    conn.mav.param_set_send(1, 1, name, wire, qp.MAV_PARAM_TYPE_INT32)
    assert recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == name.decode()) is not None


def _set_real(conn, name: bytes, value: float) -> None:
    conn.mav.param_set_send(1, 1, name, value, qp.MAV_PARAM_TYPE_REAL32)
    assert recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == name.decode()) is not None


def test_offboard_is_refused_before_the_command_stream_and_accepted_after():
    with running_vehicle() as (vehicle, conn):
        ack = set_mode(conn, OFFBOARD)
        assert ack.result == qp.MAV_RESULT_TEMPORARILY_REJECTED
        assert recv(conn, "STATUSTEXT", 2.0, lambda m: "Offboard" in m.text) is not None
        # Half a second of commands is not enough (PX4 wants > 2 Hz for 1 s); the stream's
        # length is counted on the vehicle's clock, as the vehicle counts it.
        start = vehicle.now_s
        stream_motors(conn, HOVER_U, 0.5)
        if vehicle.now_s - start < 0.95:  # else a loaded wall clock ran ahead of the test
            assert set_mode(conn, OFFBOARD).result == qp.MAV_RESULT_TEMPORARILY_REJECTED
        stream_for_vehicle_time(conn, vehicle, 1.2, HOVER_U)
        send_motor(conn, HOVER_U)
        assert set_mode(conn, OFFBOARD).result == qp.MAV_RESULT_ACCEPTED
        hb = recv(conn, "HEARTBEAT", 2.0, lambda m: (m.custom_mode >> 16) & 0xFF == OFFBOARD)
        assert hb is not None


def test_a_slow_command_stream_does_not_allow_offboard():
    with running_vehicle() as (_, conn):
        stream_motors(conn, HOVER_U, 1.6, rate_hz=1.5)
        assert set_mode(conn, OFFBOARD).result == qp.MAV_RESULT_TEMPORARILY_REJECTED


def test_motor_commands_drive_the_rotors_in_offboard_and_nan_never_does():
    with running_vehicle() as (vehicle, conn):
        stream_for_vehicle_time(conn, vehicle, 1.5, HOVER_U)
        send_motor(conn, HOVER_U)
        assert set_mode(conn, OFFBOARD).result == qp.MAV_RESULT_ACCEPTED
        # Motor 1 (PX4) a bit faster: ACTUATOR_OUTPUT_STATUS shows exactly that, per PX4 motor.
        u = [0.72, 0.7, 0.69, 0.7]
        for _ in range(5):
            send_motor(conn, u)
            drain(conn, time.monotonic() + 0.02)
        out = recv(
            conn, "ACTUATOR_OUTPUT_STATUS", 1.0, lambda m: np.allclose(m.actuator[:4], u, atol=1e-6)
        )
        assert out is not None
        refused_before = vehicle.fc.refused_motor_commands
        bad = [
            [math.nan, 0.7, 0.7, 0.7],
            [0.7, math.inf, 0.7, 0.7],
            [0.7, 0.7, 1.5, 0.7],
            [0.7, 0.7, 0.7, -0.1],
        ]
        for b in bad:
            send_motor(conn, b)
        deadline = time.monotonic() + 0.5
        texts = []
        while time.monotonic() < deadline:
            m = recv(conn, ("ACTUATOR_OUTPUT_STATUS", "STATUSTEXT"), 0.2)
            if m is not None and m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif m is not None:
                assert np.allclose(m.actuator[:4], u, atol=1e-6)
        assert vehicle.fc.refused_motor_commands - refused_before == len(bad)
        assert any("refused" in t for t in texts)


def test_hil_actuator_controls_are_motor_commands_too():
    with running_vehicle() as (vehicle, conn):

        def hil():
            conn.mav.hil_actuator_controls_send(0, HOVER_U + [0.0] * 12, 0, 0)

        stream_for_vehicle_time(conn, vehicle, 1.5, send=hil)
        assert set_mode(conn, OFFBOARD).result == qp.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(
    ("action", "check"),
    [
        (5, lambda hb: hb.custom_mode == HOLD_CUSTOM_MODE),
        (4, lambda hb: hb.custom_mode == LAND_CUSTOM_MODE),
        (6, lambda hb: hb.system_status == qp.MAV_STATE_FLIGHT_TERMINATION),
        (7, lambda hb: not hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED),
    ],
    ids=["hold", "land", "terminate", "disarm"],
)
def test_offboard_loss_takes_the_action_on_the_vehicle_clock_within_10ms(action, check):
    with running_vehicle() as (vehicle, conn):
        noted = _note_failsafe(vehicle)
        _set_real(conn, b"COM_OF_LOSS_T", LOSS_T_S)
        _set_int(conn, b"COM_OBL_RC_ACT", action)
        stream_for_vehicle_time(conn, vehicle, 1.3, HOVER_U)  # OFFBOARD needs 1 s of them
        send_motor(conn, HOVER_U)
        assert set_mode(conn, OFFBOARD).result == qp.MAV_RESULT_ACCEPTED
        stream_motors(conn, HOVER_U, 0.3)
        text = recv(conn, "STATUSTEXT", 5.0, lambda m: "Failsafe" in m.text)
        assert text is not None and len(noted) == 1
        # Vehicle time from the last accepted command to the tick that took the action: past
        # COM_OF_LOSS_T, by at most a real-time catch-up batch (10 ticks) and one tick, however
        # late the machine ran the loop.
        failsafe_s, last_valid_s = noted[0]
        late_s = failsafe_s - last_valid_s - LOSS_T_S
        assert 0.0 < late_s <= (CATCH_UP_MAX_TICKS + 1) * 1e-3, f"{late_s * 1e3:.1f} ms late"
        hb = recv(conn, "HEARTBEAT", 2.0)
        assert check(hb)
        if action != 7:
            assert hb.system_status in (qp.MAV_STATE_CRITICAL, qp.MAV_STATE_FLIGHT_TERMINATION)
        else:
            assert hb.system_status == qp.MAV_STATE_CRITICAL


def _note_failsafe(vehicle) -> list[tuple[float, float]]:
    """(vehicle time of the tick that raised the failsafe, vehicle time of the last accepted
    motor command), noted in the vehicle's own loop (``FlightController.update`` runs every
    physics tick or catch-up batch with the vehicle time)."""
    fc = vehicle.fc
    update = fc.update
    noted: list[tuple[float, float]] = []

    def update_and_note(now_s: float, x: np.ndarray) -> None:
        was = fc.failsafe
        update(now_s, x)
        if fc.failsafe and not was:
            noted.append((now_s, fc.last_valid_s))

    fc.update = update_and_note
    return noted
