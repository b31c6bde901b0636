"""What each of ``quadpayload sim``'s options does, seen from outside: the vehicle runs as its
own process and the test reads its MAVLink (and its CAN bus, and its parameter file).

``--spawn-altitude``, ``--imu-noise``, ``--write-params``, ``--lockstep --lockstep-period``
share one vehicle; ``--can-node-id`` has its own.
"""

from __future__ import annotations

import math
import shutil
import time

import can
import numpy as np
import pytest

from benchmarks.can_probe import free_port_range
from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, read_params
from quadpayload.sim.wire import can_udp  # noqa: F401 - registers the qp_udp interface
from tests.bridge_harness import cli
from tests.vehicle_support import client, command, free_udp_port, qp, recv, send_motor

BOUND_S = 30.0  # bounds a broken run; no speed goal
PERIOD_S = 0.01
HOVER_U = [0.7] * 4


def _start(*args: str, port: int):
    import subprocess

    return subprocess.Popen(cli("sim", "--link", f"udpout:127.0.0.1:{port}", *args),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip


def _stop(proc) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except Exception:
        proc.kill()
        proc.wait(timeout=10)


def _read_param(conn, name: str):
    conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    return recv(conn, "PARAM_VALUE", BOUND_S, lambda m: m.param_id == name)


@pytest.fixture(scope="module")
def lockstep_vehicle(tmp_path_factory):
    """One lockstep vehicle (10 ms per command) from a copy of the shipped parameters, written
    back, hovering with its payload 3.5 m up, with 0.5 m/s^2 and 0.02 rad/s IMU noise."""
    d = tmp_path_factory.mktemp("sim")
    params = d / "vehicle.params"
    shutil.copy(DEFAULT_PARAMS_PATH, params)
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    proc = _start("--params", str(params), "--write-params", "--spawn", "hover",
                  "--spawn-altitude", "3.5", "--imu-noise", "0.5", "0.02", "--truth",
                  "--lockstep", "--lockstep-period", str(PERIOD_S), port=port)  # fmt: skip
    try:
        # ready: its heartbeat says ACTIVE or STANDBY, no longer BOOT (physics built)
        hb = recv(conn, "HEARTBEAT", BOUND_S * 4, lambda m: m.system_status != 1)
        assert hb is not None, "the vehicle never became ready"
        yield conn, params
    finally:
        _stop(proc)
        conn.close()


def _ticks(conn, n: int) -> list:
    """Send ``n`` hover commands, one per tick, each after the PAYLOAD_STATE of the last."""
    states = []
    for _ in range(n):
        send_motor(conn, HOVER_U)
        m = recv(conn, "PAYLOAD_STATE", BOUND_S)
        assert m is not None, "no tick after a command"
        states.append(m)
    return states


def test_lockstep_period_is_the_vehicle_time_per_command(lockstep_vehicle):
    conn, _ = lockstep_vehicle
    states = _ticks(conn, 30)
    steps_us = np.diff([m.time_usec for m in states])
    assert steps_us.tolist() == [round(PERIOD_S * 1e6)] * 29


def test_spawn_altitude_puts_the_payload_there(lockstep_vehicle):
    conn, _ = lockstep_vehicle
    (m,) = _ticks(conn, 1)
    assert -m.z == pytest.approx(3.5, abs=0.02)  # NED z: down
    assert math.hypot(m.x, m.y) < 0.02


def test_imu_noise_sets_the_parameters_and_the_readings(lockstep_vehicle):
    conn, _ = lockstep_vehicle
    assert _read_param(conn, "SIM_ACC_NOISE").param_value == pytest.approx(0.5)
    assert _read_param(conn, "SIM_GYR_NOISE").param_value == pytest.approx(0.02)
    ack = command(conn, qp.MAV_CMD_SET_MESSAGE_INTERVAL, qp.MAVLINK_MSG_ID_HIGHRES_IMU, 10_000)
    assert ack.result == qp.MAV_RESULT_ACCEPTED
    gyro = []
    deadline = time.monotonic() + BOUND_S
    while len(gyro) < 60:
        assert time.monotonic() < deadline, "too few HIGHRES_IMU samples"
        send_motor(conn, HOVER_U)
        while (m := conn.recv_match(type=["HIGHRES_IMU", "PAYLOAD_STATE"], blocking=True,
                                    timeout=BOUND_S)).get_type() != "PAYLOAD_STATE":  # fmt: skip
            gyro.append([m.xgyro, m.ygyro, m.zgyro])
    # hovering: the readings' spread is the noise (the motion's own rates are far below it)
    spread = np.std(np.array(gyro), axis=0)
    assert spread == pytest.approx([0.02] * 3, rel=0.4)


def test_write_params_writes_an_accepted_set_back_to_the_file(lockstep_vehicle):
    conn, path = lockstep_vehicle
    before = float(read_params(path).params["QP_MASS_PAY"])
    conn.mav.param_set_send(1, 1, b"QP_MASS_PAY", 0.0875, 9)
    echo = recv(conn, "PARAM_VALUE", BOUND_S, lambda m: m.param_id == "QP_MASS_PAY")
    assert echo.param_value == pytest.approx(0.0875)
    deadline = time.monotonic() + BOUND_S
    while float(read_params(path).params["QP_MASS_PAY"]) != pytest.approx(0.0875):
        assert time.monotonic() < deadline, "the accepted value never reached the file"
        time.sleep(0.05)
    assert before != pytest.approx(0.0875)


def test_can_node_id_is_the_vehicle_s_dronecan_source_id(tmp_path):
    base = free_port_range(2)
    channel = f"{base}-{base + 1}"
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    proc = _start("--spawn", "hover", "--can-interface", "qp_udp", "--can-channel", channel,
                  "--can-node-id", "42", port=port)  # fmt: skip
    try:
        assert recv(conn, "HEARTBEAT", BOUND_S * 4) is not None
        sources = set()
        with can.Bus(interface="qp_udp", channel=channel) as bus:
            deadline = time.monotonic() + BOUND_S
            while len(sources) == 0 and time.monotonic() < deadline:
                m = bus.recv(timeout=0.2)
                if m is not None and m.is_extended_id:
                    sources.add(m.arbitration_id & 0x7F)  # DroneCAN: source node id, bits 0-6
        assert sources == {42}
    finally:
        _stop(proc)
        conn.close()
