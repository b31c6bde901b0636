"""The vehicle's uXRCE-DDS telemetry is its MAVLink telemetry: the same estimate, the same IMU,
PX4's timestamps.

A lockstep vehicle in this process with its DDS endpoint; a pymavlink client steps it and
reads each step's telemetry up to PAYLOAD_STATE (``truth=True``: the truth to compare with),
a Cyclone DDS participant reads /fmu/out with types built from PX4's ``.msg`` text.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from quadpayload.firmware_params import Airframe
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from tests.px4_msg_types import msg_type, next_domain
from tests.vehicle_support import HOVER, client, free_udp_port

pytest.importorskip("cyclonedds")

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

from quadpayload.sim.wire.dds import open_participant  # noqa: E402

PERIOD_S = 0.004
CABLE_M = Airframe.from_file().cable_length_m
VehicleOdometry = msg_type("VehicleOdometry")
SensorCombined = msg_type("SensorCombined")


def _readers(domain: int):
    dp = open_participant(domain)
    qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
              Policy.History.KeepLast(2000))  # fmt: skip
    return dp, {
        name: DataReader(dp, Topic(dp, f"rt/fmu/out/{name}", cls), qos=qos)
        for name, cls in (
            ("vehicle_odometry", VehicleOdometry),
            ("sensor_combined", SensorCombined),
        )
    }


def _quad_ned(ps) -> np.ndarray:
    a, b = ps.alpha, ps.beta
    rho_ned = np.array([-math.sin(b), math.cos(a) * math.cos(b), -math.sin(a) * math.cos(b)])
    return np.array([ps.x, ps.y, ps.z]) + CABLE_M * rho_ned


def _lockstep_run(n_steps: int, domain: int, **config):
    """(MAVLink messages by type, DDS samples by topic) of ``n_steps`` lockstep steps."""
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    vehicle = VehicleRuntime(VehicleConfig(
        links=(f"udpout:127.0.0.1:{port}",), lockstep=True, lockstep_period_s=PERIOD_S,
        spawn=HOVER, truth=True, dds=True, dds_domain=domain, **config))  # fmt: skip
    _, readers = _readers(domain)
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    mav: dict[str, list] = {}
    dds: dict[str, list] = {name: [] for name in readers}
    try:
        deadline = time.monotonic() + 30.0
        while not all(r.get_matched_publications() for r in readers.values()):
            assert time.monotonic() < deadline, "the vehicle's DDS writers were not discovered"
            time.sleep(0.01)
        types = ["PAYLOAD_STATE", "ODOMETRY", "HIGHRES_IMU"]
        for k in range(n_steps):
            while True:
                m = conn.recv_match(type=types, blocking=True, timeout=5.0)
                assert m is not None, f"no telemetry at step {k}"
                mav.setdefault(m.get_type(), []).append(m)
                if m.get_type() == "PAYLOAD_STATE":
                    break
            for name, r in readers.items():
                dds[name] += r.take(N=200)
            conn.mav.set_actuator_control_target_send(k + 1, 0, 1, 1, [0.0] * 8)
        time.sleep(0.05)  # the last step's samples (they are on their way: no wait for more)
        for name, r in readers.items():
            dds[name] += r.take(N=200)
    finally:
        vehicle.stop()
        thread.join(5.0)
        conn.close()
    return mav, dds


def test_dds_odometry_and_imu_are_the_mavlink_estimate_and_imu_with_px4s_stamps():
    mav, dds = _lockstep_run(400, next_domain(), realism="nominal", seed=3)
    odom = {m.time_usec: m for m in mav["ODOMETRY"]}
    truth = {m.time_usec: m for m in mav["PAYLOAD_STATE"]}
    matched, err = 0, []
    for s in dds["vehicle_odometry"]:
        # PX4's stamps: published now, sampled earlier by the estimate's latency (10 ms)
        assert s.timestamp - s.timestamp_sample >= 10_000 - 1, (s.timestamp, s.timestamp_sample)
        assert s.position_variance[0] == pytest.approx(0.01**2, rel=1e-3)
        m = odom.get(s.timestamp_sample)
        if m is None:
            continue
        matched += 1
        np.testing.assert_allclose(s.position, [m.x, m.y, m.z], atol=1e-5)
        np.testing.assert_allclose(s.velocity, [m.vx, m.vy, m.vz], atol=1e-5)
        np.testing.assert_allclose(s.q, m.q, atol=1e-6)
        err.append(np.array(s.position) - _quad_ned(truth[s.timestamp_sample]))
    assert matched > 30  # MAVLink's ODOMETRY runs at its stream rate, DDS's every step
    # The estimate, not the truth: SIM_POS_NOISE's 1 cm.
    assert np.std(np.array(err), axis=0) == pytest.approx([0.01] * 3, rel=0.35)
    imu = {m.time_usec: m for m in mav["HIGHRES_IMU"]}
    matched = 0
    for s in dds["sensor_combined"]:
        m = imu.get(s.timestamp)
        if m is not None:
            matched += 1
            np.testing.assert_allclose(s.accelerometer_m_s2, [m.xacc, m.yacc, m.zacc], atol=1e-5)
            np.testing.assert_allclose(s.gyro_rad, [m.xgyro, m.ygyro, m.zgyro], atol=1e-6)
    assert matched > 20


def test_a_lockstep_vehicle_stamps_in_boot_time_and_a_real_time_one_on_the_agents_clock():
    """PX4's client adds its time-sync offset to the stamps; a lockstep vehicle does not sync
    (its clock does not run with the agent's: UXRCE_DDS_SYNCT off, as PX4 advises in SITL)."""
    _, dds = _lockstep_run(20, next_domain(), realism="ideal")
    assert dds["vehicle_odometry"] and all(s.timestamp < 10**9 for s in dds["vehicle_odometry"])
    domain = next_domain()
    _, readers = _readers(domain)
    vehicle = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{free_udp_port()}",),
                                           spawn=HOVER, realism="ideal", dds=True,
                                           dds_domain=domain))  # fmt: skip
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        got = []
        deadline = time.monotonic() + 30.0
        while not got:
            assert time.monotonic() < deadline, "no odometry from the real-time vehicle"
            got = readers["vehicle_odometry"].take(N=10)
            time.sleep(0.01)
        now_us = time.time_ns() // 1000
        # UNIX time (the agent's clock), not boot time; within the offset's own jitter
        assert abs(got[-1].timestamp - now_us) < 5_000_000
        assert vehicle.dds.time_offset_us > 10**15
    finally:
        vehicle.stop()
        thread.join(5.0)
