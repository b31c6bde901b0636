"""A pymavlink client over loopback UDP sees a PX4-like vehicle: identity, modes, commands,
parameters and stream rates."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest

from quadpayload.firmware_params import Airframe
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import command, recv, running_vehicle, set_mode

HOLD_CUSTOM_MODE = (4 << 16) | (3 << 24)
LAND_CUSTOM_MODE = (4 << 16) | (6 << 24)


@pytest.fixture(scope="module")
def vehicle():
    with running_vehicle() as (v, conn):
        yield v, conn


class TestIdentity:
    def test_heartbeat_is_px4_quadrotor_armed_in_hold(self, vehicle):
        _, conn = vehicle
        hb = recv(conn, "HEARTBEAT", 3.0)
        hdr = hb.get_header()
        assert (hdr.srcSystem, hdr.srcComponent) == (1, 1)
        assert hb.type == qp.MAV_TYPE_QUADROTOR
        assert hb.autopilot == qp.MAV_AUTOPILOT_PX4
        assert hb.base_mode & qp.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == HOLD_CUSTOM_MODE
        assert (hb.custom_mode >> 16) & 0xFF == 4 and (hb.custom_mode >> 24) & 0xFF == 3
        assert hb.system_status == qp.MAV_STATE_ACTIVE

    def test_heartbeats_come_every_second_of_vehicle_time(self, vehicle):
        # Judged on the vehicle's clock: the ATTITUDE sent next after each heartbeat carries
        # its time (both leave in the same telemetry pass; a catch-up batch after a stall
        # moves a pass by at most 10 ticks), however late this machine runs the loop.
        _, conn = vehicle
        stamps = []
        for _ in range(2):
            assert recv(conn, "HEARTBEAT", 5.0) is not None
            att = recv(conn, "ATTITUDE", 5.0)
            assert att is not None
            stamps.append(att.time_boot_ms)
        assert abs(stamps[1] - stamps[0] - 1000) <= 10, stamps

    def test_autopilot_version_on_request_has_bytewise_params_and_a_stable_uid(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_REQUEST_MESSAGE, qp.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == qp.MAV_RESULT_ACCEPTED
        av = recv(conn, "AUTOPILOT_VERSION", 2.0)
        assert av.capabilities & qp.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert av.capabilities & qp.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert not av.capabilities & qp.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        assert av.uid != 0
        command(conn, qp.MAV_CMD_REQUEST_MESSAGE, qp.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        again = recv(conn, "AUTOPILOT_VERSION", 2.0)
        assert again.uid == av.uid

    def test_extended_sys_state_says_in_air(self, vehicle):
        _, conn = vehicle
        ess = recv(conn, "EXTENDED_SYS_STATE", 2.0)
        assert ess.landed_state == qp.MAV_LANDED_STATE_IN_AIR


class TestCommands:
    def test_unsupported_command_is_answered_unsupported(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_DO_SET_SERVO, 1, 1500)
        assert ack.result == qp.MAV_RESULT_UNSUPPORTED

    def test_ack_is_addressed_to_the_sender(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_DO_SET_SERVO, 1, 1500)
        assert (ack.target_system, ack.target_component) == (255, 190)

    def test_target_component_0_is_accepted(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_component=0)
        assert ack.result == qp.MAV_RESULT_ACCEPTED

    def test_command_for_another_component_is_ignored(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_component=42, timeout_s=0.5)
        assert ack is None

    def test_disarm_in_the_air_is_refused_without_force(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack.result == qp.MAV_RESULT_TEMPORARILY_REJECTED
        text = recv(conn, "STATUSTEXT", 2.0, lambda m: "Disarm" in m.text)
        assert text is not None
        hb = recv(conn, "HEARTBEAT", 2.0)
        assert hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED

    def test_command_int_is_handled_like_command_long(self, vehicle):
        _, conn = vehicle
        conn.mav.command_int_send(1, 1, 0, qp.MAV_CMD_DO_SET_SERVO, 0, 0, 1, 1500, 0, 0, 0, 0, 0)
        ack = recv(conn, "COMMAND_ACK", 2.0, lambda m: m.command == qp.MAV_CMD_DO_SET_SERVO)
        assert ack.result == qp.MAV_RESULT_UNSUPPORTED

    def test_unknown_mode_is_unsupported(self, vehicle):
        _, conn = vehicle
        ack = set_mode(conn, 3)  # POSCTL: not implemented
        assert ack.result == qp.MAV_RESULT_UNSUPPORTED

    def test_timesync_request_is_answered_with_our_clock(self, vehicle):
        _, conn = vehicle
        conn.mav.timesync_send(0, 123456789)
        ts = recv(conn, "TIMESYNC", 2.0, lambda m: m.ts1 == 123456789 and m.tc1 != 0)
        assert ts is not None and ts.tc1 > 0

    def test_mavftp_is_refused_with_a_nak(self, vehicle):
        _, conn = vehicle
        payload = [0] * 251
        payload[0:2] = [7, 0]  # seq 7
        payload[3] = 4  # OpenFileRO
        conn.mav.file_transfer_protocol_send(0, 1, 1, payload)
        reply = recv(conn, "FILE_TRANSFER_PROTOCOL", 2.0)
        data = bytes(reply.payload)
        assert data[3] == 129  # NAK
        assert data[5] == 4  # answering OpenFileRO
        assert int.from_bytes(data[0:2], "little") == 8


class TestStreams:
    def test_set_message_interval_changes_the_rate_within_10_percent(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, qp.MAVLINK_MSG_ID_ATTITUDE, 40000)
        assert ack.result == qp.MAV_RESULT_ACCEPTED
        recv(conn, "ATTITUDE", 1.0)
        # Count by the vehicle's own timestamps: the rate on the vehicle's clock.
        stamps = []
        deadline = time.monotonic() + 30.0  # bounds a broken run; the rate is judged below
        while time.monotonic() < deadline and len(stamps) < 60:
            m = recv(conn, "ATTITUDE", 1.0)
            if m is not None:
                stamps.append(m.time_boot_ms)
        assert len(stamps) >= 40
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-3)
        assert rate == pytest.approx(25.0, rel=0.10)
        command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, qp.MAVLINK_MSG_ID_ATTITUDE, 0)

    def test_disabled_stream_stops(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, qp.MAVLINK_MSG_ID_ODOMETRY, -1)
        assert ack.result == qp.MAV_RESULT_ACCEPTED
        recv(conn, "HEARTBEAT", 2.0)  # let in-flight samples pass
        assert recv(conn, "ODOMETRY", 0.5) is None
        command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, qp.MAVLINK_MSG_ID_ODOMETRY, 0)
        assert recv(conn, "ODOMETRY", 1.0) is not None

    def test_interval_of_an_unknown_message_is_unsupported(self, vehicle):
        _, conn = vehicle
        ack = command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)
        assert ack.result == qp.MAV_RESULT_UNSUPPORTED

    def test_one_batch_describes_one_physics_instant(self, vehicle):
        """PAYLOAD_STATE and HIGHRES_IMU sampled together carry the same time stamp."""
        _, conn = vehicle
        imu = recv(conn, "HIGHRES_IMU", 2.0)
        pay = recv(conn, "PAYLOAD_STATE", 2.0)
        assert imu.time_usec == pay.time_usec

    def test_hover_telemetry_is_consistent(self, vehicle, airframe):
        _, conn = vehicle
        pay = recv(conn, "PAYLOAD_STATE", 2.0)
        lpos = recv(conn, "LOCAL_POSITION_NED", 2.0)
        assert pay.alpha == pytest.approx(math.pi / 2, abs=1e-3)
        assert pay.beta == pytest.approx(0.0, abs=1e-3)
        assert pay.taut == 1
        assert pay.tension == pytest.approx(
            airframe.payload_mass_kg * airframe.gravity_m_s2, rel=1e-2
        )
        # The quad is one cable length above the payload (NED: more negative z).
        assert lpos.z - pay.z == pytest.approx(-airframe.cable_length_m, abs=1e-2)
        gpi = recv(conn, "GLOBAL_POSITION_INT", 2.0)
        assert gpi.relative_alt == pytest.approx(-lpos.z * 1e3, abs=20)
        assert gpi.lat == pytest.approx(473977420, abs=20)
        home = recv(conn, "HOME_POSITION", 3.0)
        assert (home.latitude, home.longitude) == (473977420, 85455940)


class TestParameters:
    def test_full_list_is_consistent_and_integers_are_bytewise(self, vehicle):
        v, conn = vehicle
        conn.mav.param_request_list_send(1, 1)
        seen = {}
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            m = recv(conn, "PARAM_VALUE", 1.0)
            if m is None:
                break
            seen[m.param_index] = m
            if len(seen) == m.param_count:
                break
        counts = {m.param_count for m in seen.values()}
        assert len(counts) == 1
        count = counts.pop()
        assert sorted(seen) == list(range(count))
        assert len({m.param_id for m in seen.values()}) == count
        by_name = {m.param_id: m for m in seen.values()}
        sysid = by_name["MAV_SYS_ID"]
        assert sysid.param_type == qp.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
        lat = by_name["SIH_LOC_LAT0"]
        assert struct.unpack("<i", struct.pack("<f", lat.param_value))[0] == 473977420
        assert by_name["QP_MASS_PAY"].param_value == pytest.approx(0.05)

    def test_read_by_name_and_by_index_agree(self, vehicle):
        _, conn = vehicle
        conn.mav.param_request_read_send(1, 1, b"QP_CABLE_LEN", -1)
        by_name = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "QP_CABLE_LEN")
        conn.mav.param_request_read_send(1, 1, b"", by_name.param_index)
        by_index = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_index == by_name.param_index)
        assert by_index.param_id == "QP_CABLE_LEN"
        assert by_index.param_value == pytest.approx(0.5)

    def test_out_of_range_value_is_refused_with_the_unchanged_value(self, vehicle):
        _, conn = vehicle
        conn.mav.param_set_send(1, 1, b"QP_MASS_PAY", 1e6, qp.MAV_PARAM_TYPE_REAL32)
        reply = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "QP_MASS_PAY")
        assert reply.param_value == pytest.approx(0.05)
        text = recv(conn, "STATUSTEXT", 2.0, lambda m: "QP_MASS_PAY" in m.text)
        assert text is not None

    def test_nan_value_is_refused(self, vehicle):
        _, conn = vehicle
        conn.mav.param_set_send(1, 1, b"QP_CABLE_LEN", math.nan, qp.MAV_PARAM_TYPE_REAL32)
        reply = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "QP_CABLE_LEN")
        assert reply.param_value == pytest.approx(0.5)

    def test_integer_set_bytewise_is_taken(self, vehicle):
        _, conn = vehicle
        wire = struct.unpack("<f", struct.pack("<i", 4))[0]
        conn.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", wire, qp.MAV_PARAM_TYPE_INT32)
        reply = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
        assert struct.unpack("<i", struct.pack("<f", reply.param_value))[0] == 4
        wire = struct.unpack("<f", struct.pack("<i", 5))[0]
        conn.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", wire, qp.MAV_PARAM_TYPE_INT32)
        recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")


def test_a_heavier_payload_changes_the_physics():
    """PARAM_SET QP_MASS_PAY live: the hold controller needs more thrust to carry it."""
    heavier = 0.15
    af = Airframe.paper()
    with running_vehicle() as (_, conn):
        before = recv(conn, "ACTUATOR_OUTPUT_STATUS", 2.0)
        u_before = np.array(before.actuator[:4])
        assert u_before == pytest.approx(0.7, abs=0.01)
        conn.mav.param_set_send(1, 1, b"QP_MASS_PAY", heavier, qp.MAV_PARAM_TYPE_REAL32)
        reply = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "QP_MASS_PAY")
        assert reply.param_value == pytest.approx(heavier)
        # New hover: 4 CT u^2 = (mQ + mP) g.
        u_expected = math.sqrt((af.quad_mass_kg + heavier) * af.gravity_m_s2 / (4 * 3.0))
        deadline = time.monotonic() + 8.0
        u_after = None
        while time.monotonic() < deadline:
            m = recv(conn, "ACTUATOR_OUTPUT_STATUS", 1.0)
            u_after = np.array(m.actuator[:4])
            if np.allclose(u_after, u_expected, atol=0.01):
                break
        assert u_after == pytest.approx(np.full(4, u_expected), abs=0.01)
        pay = recv(conn, "PAYLOAD_STATE", 2.0)
        assert pay.tension == pytest.approx(heavier * af.gravity_m_s2, rel=0.05)


def test_forced_disarm_in_the_air_is_accepted_and_the_vehicle_falls():
    with running_vehicle() as (_, conn):
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        assert ack.result == qp.MAV_RESULT_ACCEPTED
        pay = recv(conn, "PAYLOAD_STATE", 1.0, lambda m: m.vz > 1.0)
        assert pay is not None  # falling (NED: positive down)
        out = recv(conn, "ACTUATOR_OUTPUT_STATUS", 1.0)
        assert max(out.actuator[:4]) == 0.0
        hb = recv(conn, "HEARTBEAT", 2.0)
        assert not hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED
        ess = recv(
            conn,
            "EXTENDED_SYS_STATE",
            3.0,
            lambda m: m.landed_state == qp.MAV_LANDED_STATE_ON_GROUND,
        )
        assert ess is not None
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == qp.MAV_RESULT_ACCEPTED


def test_land_mode_lowers_the_payload_to_the_ground_and_disarms():
    with running_vehicle() as (_, conn):
        ack = command(conn, qp.MAV_CMD_NAV_LAND)
        assert ack.result == qp.MAV_RESULT_ACCEPTED
        hb = recv(conn, "HEARTBEAT", 2.0, lambda m: m.custom_mode == LAND_CUSTOM_MODE)
        assert hb is not None
        ess = recv(conn, "EXTENDED_SYS_STATE", 2.0)
        assert ess.landed_state == qp.MAV_LANDED_STATE_LANDING
        # Payload 2 m at 0.7 m/s, the quad aside and down (~4.5 s), then COM_DISARM_LAND = 2 s.
        text = recv(conn, "STATUSTEXT", 16.0, lambda m: "Disarmed by landing" in m.text)
        assert text is not None
        pay = recv(conn, "PAYLOAD_STATE", 1.0)
        assert pay.z == pytest.approx(0.0, abs=0.06)
