"""The bridge's state over DDS: PX4's /fmu/out samples -> the estimator's readings.

The conversions are checked against independent computations (scipy's rotations, PX4's
mode numbers, the readings' paper-frame layout); the link with real Cyclone DDS participants
on loopback and a real MAVLink socket pair.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink import mavutil
from scipy.spatial.transform import Rotation

from quadpayload.bridge.estimation import SensorNoise
from quadpayload.bridge.flight import connection as link
from quadpayload.bridge.flight import sensor_inputs as si
from quadpayload.bridge.flight.dds_state import (
    DdsStateLink,
    DdsTimeBase,
    esc_view,
    heartbeat_view,
    imu_view,
    odometry_views,
    stamps_are_unix_time,
)
from quadpayload.bridge.flight.telemetry import attitude_to_paper
from tests.bridge_harness import free_udp_port
from tests.px4_msg_types import next_domain

pytest.importorskip("cyclonedds")

from quadpayload.sim.wire import dds as px4  # noqa: E402

NOISE = SensorNoise()
EULER = (0.1, -0.2, 2.5)  # roll, pitch, yaw (NED/FRD), rad


def _odometry(velocity_frame: int = 1, pose_frame: int = 1, velocity=(1.0, -2.0, 0.5)):
    w, x, y, z = Rotation.from_euler("ZYX", EULER[::-1]).as_quat(scalar_first=True)
    return px4.VehicleOdometry(
        timestamp=1_250_000, timestamp_sample=1_240_000, pose_frame=pose_frame,
        position=[3.0, -4.0, -5.0], q=[w, x, y, z], velocity_frame=velocity_frame,
        velocity=list(velocity), angular_velocity=[0.3, -0.1, 0.05],
        position_variance=[1e-4] * 3, orientation_variance=[1e-5] * 3,
        velocity_variance=[1e-3] * 3,
    )  # fmt: skip


def test_odometry_is_the_position_and_attitude_readings_at_its_sample_time():
    views = odometry_views(_odometry(), 1_240_000, 1, 1)
    assert [v.get_type() for v in views] == ["LOCAL_POSITION_NED", "ATTITUDE"]
    pos = si.CONVERTERS["LOCAL_POSITION_NED"](views[0], NOISE)
    att = si.CONVERTERS["ATTITUDE"](views[1], NOISE)
    assert pos.t_s == att.t_s == pytest.approx(1.24)
    # NED -> NWU: (x, -y, -z) for position and velocity.
    np.testing.assert_allclose(pos.z, [3.0, 4.0, 5.0, 1.0, 2.0, -0.5], atol=1e-6)
    # Euler angles of PX4's quaternion, then the paper's (roll, -pitch, -yaw) and FLU rates.
    np.testing.assert_allclose(att.z, [0.1, 0.2, -2.5, 0.3, 0.1, -0.05], atol=1e-6)
    attitude_to_paper(views[1])  # the flight's own check of the tick message passes


def test_body_frame_velocity_is_rotated_into_ned():
    v_body = np.array([1.0, 0.5, -0.2])
    views = odometry_views(_odometry(velocity_frame=3, velocity=v_body), 0, 1, 1)
    expected = Rotation.from_euler("ZYX", EULER[::-1]).apply(v_body)
    np.testing.assert_allclose([views[0].vx, views[0].vy, views[0].vz], expected, atol=1e-6)


def test_a_heading_free_pose_or_an_unknown_velocity_frame_gives_no_usable_reading():
    assert odometry_views(_odometry(pose_frame=2), 0, 1, 1) == []
    views = odometry_views(_odometry(velocity_frame=0), 0, 1, 1)
    assert all(math.isnan(getattr(views[0], n)) for n in ("vx", "vy", "vz"))


def test_sensor_combined_is_the_accelerometer_at_its_own_sample_time():
    sc = px4.SensorCombined(timestamp=2_000_000, gyro_rad=[0.0, 0.0, 0.1],
                            accelerometer_timestamp_relative=-1500,
                            accelerometer_m_s2=[0.2, -0.1, -9.8])  # fmt: skip
    r = si.CONVERTERS["HIGHRES_IMU"](imu_view(sc, 2_000_000, 1, 1), NOISE)
    assert r.t_s == pytest.approx(1.9985)
    np.testing.assert_allclose(r.z, [0.2, 0.1, 9.8], atol=1e-6)  # FRD -> FLU


def test_esc_reports_are_placed_by_their_actuator_function():
    reports = [px4.EscReport() for _ in range(8)]
    for slot, (motor, rpm) in enumerate([(2, 6300), (0, 6100), (3, 6400), (1, 6200)]):
        reports[slot] = px4.EscReport(esc_rpm=rpm, actuator_function=101 + motor)
    view = esc_view(px4.EscStatus(timestamp=5, esc_count=4, esc=reports), 5, 1, 1)
    assert view.rpm == [6100, 6200, 6300, 6400]  # PX4 motor order
    # model rotor i is PX4 motor model_order[i]
    omega = si.esc_speeds_rad_s(view, (1, 3, 0, 2))
    np.testing.assert_allclose(omega, np.array([6200, 6400, 6100, 6300]) * math.pi / 30)
    # fewer than four motors reported: no reading
    assert esc_view(px4.EscStatus(timestamp=5, esc_count=3, esc=reports), 5, 1, 1) is None


@pytest.mark.parametrize(("nav_state", "mode"), [(14, "offboard"), (4, "hold"), (18, "land")])
def test_vehicle_status_is_the_heartbeat_mode_and_arming(nav_state, mode):
    for arming, armed in ((2, True), (1, False)):
        hb = heartbeat_view(px4.VehicleStatus(nav_state=nav_state, arming_state=arming), 1, 1)
        assert link.mode_name(hb) == mode
        assert bool(hb.base_mode & 128) == armed


def test_synced_stamps_are_read_relative_to_the_companion_clock_and_written_back():
    now_us = 1_765_000_000_000_000  # December 2025, UNIX time
    tb = DdsTimeBase(system_clock_us=lambda: now_us)
    assert stamps_are_unix_time(now_us - 5000) and not stamps_are_unix_time(86_400_000_000)
    assert tb.reading_us(now_us - 5000) == -5000  # 5 ms old when the first one came
    assert tb.synced and tb.base_us == now_us
    assert tb.wire_us(-0.005) == now_us - 5000
    # "now" in the readings' time = the companion's monotonic clock + offset
    assert tb.offset_s(monotonic=lambda: 100.0) == pytest.approx(-100.0)
    boot = DdsTimeBase(system_clock_us=lambda: now_us)
    assert boot.reading_us(12_345_678) == 12_345_678 and boot.synced is False
    assert boot.wire_us(12.345678) == 12_345_678


def test_the_link_hands_out_dds_samples_and_keeps_mavlink_for_the_rest():
    """Real DDS participants and a MAVLink socket: the odometry comes as the tick, the
    vehicle's MAVLink ATTITUDE and HEARTBEAT (replaced by DDS) are dropped, PARAM_VALUE is
    not, nor CABLE_SENSOR once the first DDS stamp has told which clock it is on (boot time
    here: taken as it is; before, it cannot be placed and is dropped)."""
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from quadpayload.bridge.flight.dds_transport import DdsTransport
    from quadpayload.sim.wire.dialect import mavlink as qp

    link.project_dialect()
    domain = next_domain()
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="quadpayload")
    out = f"udpout:127.0.0.1:{port}"
    vehicle_mav = mavutil.mavlink_connection(out, source_system=1, source_component=1,
                                             dialect="quadpayload")  # fmt: skip
    sensor_mav = mavutil.mavlink_connection(out, source_system=1, source_component=158,
                                            dialect="quadpayload")  # fmt: skip
    conn.target_system, conn.target_component = 1, 1
    transport = DdsTransport(domain_id=domain)
    dp = px4.open_participant(domain)
    writers = {name: DataWriter(dp, Topic(dp, px4.topic_name(name), px4.topic_type(name)),
                                qos=px4.px4_writer_qos())
               for name in ("vehicle_odometry", "vehicle_status")}  # fmt: skip
    try:
        state = DdsStateLink(conn, transport)
        deadline = time.monotonic() + 30.0
        while not all(w.get_matched_subscriptions() for w in writers.values()):
            assert time.monotonic() < deadline, "the bridge's DDS readers were not discovered"
            time.sleep(0.01)
        vehicle_mav.mav.attitude_send(10, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        vehicle_mav.mav.heartbeat_send(2, 12, 1, 0, 4)
        sensor_mav.mav.cable_sensor_send(1000, 0.01, -0.02, 7, -13, 4096, 0, 1)
        vehicle_mav.mav.param_value_send(b"QP_MASS_QUAD", 1.0, 9, 1, 0)
        writers["vehicle_odometry"].write(_odometry())
        writers["vehicle_status"].write(
            px4.topic_type("vehicle_status")(nav_state=14, arming_state=2)
        )
        got = []
        deadline = time.monotonic() + 30.0
        while len(got) < 4 and time.monotonic() < deadline:
            msg = state.recv_match(blocking=True, timeout=0.5)
            if msg is not None:
                got.append(msg)
        assert state.unplaced == 1  # the CABLE_SENSOR read before any DDS stamp
        sensor_mav.mav.cable_sensor_send(2000, 0.01, -0.02, 7, -13, 4096, 0, 1)
        while len(got) < 5 and time.monotonic() < deadline:
            msg = state.recv_match(blocking=True, timeout=0.5)
            if msg is not None:
                got.append(msg)
        kinds = [m.get_type() for m in got]
        assert sorted(kinds) == sorted(["LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT",
                                        "CABLE_SENSOR", "PARAM_VALUE"]), kinds  # fmt: skip
        assert got[kinds.index("CABLE_SENSOR")].time_usec == 2000
        att = next(m for m in got if m.get_type() == "ATTITUDE")
        assert isinstance(att, type(got[kinds.index("LOCAL_POSITION_NED")]))  # a DDS view
        assert att.time_usec == 1_240_000 and att.roll == pytest.approx(0.1)
        hb = next(m for m in got if m.get_type() == "HEARTBEAT")
        assert link.mode_name(hb) == "offboard"
        assert kinds.index("LOCAL_POSITION_NED") < kinds.index("ATTITUDE")  # position first
        assert state.dropped_mavlink == 2
        assert not isinstance(next(m for m in got if m.get_type() == "CABLE_SENSOR"),
                              type(att))  # fmt: skip
        assert qp.MAVLINK_MSG_ID_CABLE_SENSOR  # the project dialect's message, over MAVLink
    finally:
        transport.close()
        for c in (conn, vehicle_mav, sensor_mav):
            c.close()


def test_synced_stamps_place_the_cable_sensor_on_their_clock_and_acks_supersede_old_status():
    """PX4 syncing its stamps to the system clock: a CABLE_SENSOR stamped "now" on the
    vehicle's boot clock lands at "now" on the DDS stamps' clock (through the TIMESYNC
    offset); a VehicleStatus written before the newest VehicleCommandAck is not handed out."""
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from quadpayload.bridge.flight.dds_transport import DdsTransport

    link.project_dialect()
    domain = next_domain()
    port = free_udp_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="quadpayload")
    sensor_mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                            source_component=158,
                                            dialect="quadpayload")  # fmt: skip
    conn.target_system, conn.target_component = 1, 1
    boot_offset_s = 1234.5  # the vehicle's boot clock minus our monotonic clock
    transport = DdsTransport(domain_id=domain)
    dp = px4.open_participant(domain)
    names = ("vehicle_odometry", "vehicle_status", "vehicle_command_ack")
    writers = {n: DataWriter(dp, Topic(dp, px4.topic_name(n), px4.topic_type(n)),
                             qos=px4.px4_writer_qos()) for n in names}  # fmt: skip
    try:
        state = DdsStateLink(conn, transport, mavlink_offset_s=boot_offset_s)
        deadline = time.monotonic() + 30.0
        while not all(w.get_matched_subscriptions() for w in writers.values()):
            assert time.monotonic() < deadline, "the bridge's DDS readers were not discovered"
            time.sleep(0.01)
        now_unix_us, t_written = time.time_ns() // 1000, time.monotonic()
        odom = _odometry()
        odom.timestamp = odom.timestamp_sample = now_unix_us
        writers["vehicle_odometry"].write(odom)
        status = px4.topic_type("vehicle_status")
        writers["vehicle_command_ack"].write(px4.VehicleCommandAck(timestamp=now_unix_us))
        writers["vehicle_status"].write(status(timestamp=now_unix_us - 1000, nav_state=4))
        writers["vehicle_status"].write(status(timestamp=now_unix_us + 1000, nav_state=14))
        got: list = []
        deadline = time.monotonic() + 30.0
        while len(got) < 3 and time.monotonic() < deadline:
            msg = state.recv_match(blocking=True, timeout=0.5)
            if msg is not None:
                got.append(msg)
        t_cable = time.monotonic()
        boot_now_us = int((t_cable + boot_offset_s) * 1e6)
        sensor_mav.mav.cable_sensor_send(boot_now_us, 0.01, -0.02, 7, -13, 4096, 0, 1)
        while len(got) < 4 and time.monotonic() < deadline:
            msg = state.recv_match(blocking=True, timeout=0.5)
            if msg is not None:
                got.append(msg)
        kinds = [m.get_type() for m in got]
        assert sorted(kinds) == ["ATTITUDE", "CABLE_SENSOR", "HEARTBEAT", "LOCAL_POSITION_NED"]
        assert state.time_base.synced
        hb = got[kinds.index("HEARTBEAT")]
        assert link.mode_name(hb) == "offboard"  # the status before the ack was dropped
        cable = got[kinds.index("CABLE_SENSOR")]
        att = got[kinds.index("ATTITUDE")]
        # both stamped "now" on their own clocks: apart by the time between the two stamps
        elapsed_us = (t_cable - t_written) * 1e6
        assert abs(cable.time_usec - att.time_usec - elapsed_us) < 20_000
        assert cable.angle_x == pytest.approx(0.01) and cable.get_srcComponent() == 158
        r = si.cable_reading(cable, NOISE)
        assert r.valid and r.t_s == pytest.approx(cable.time_usec * 1e-6)
    finally:
        transport.close()
        for c in (conn, sensor_mav):
            c.close()
