"""Lockstep: the telemetry of step k arrives before command k is awaited; runs repeat exactly."""

from __future__ import annotations

import threading

import numpy as np

from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import HOVER, client, free_udp_port, recv, send_motor

PERIOD_S = 0.004
ACK_RESULTS: list[int] = []


def _fly(commands: list[list[float]], offboard_after: int) -> list[tuple]:
    """Run a lockstep vehicle through ``commands``; return every telemetry message received
    (type and fields), HEARTBEAT's wall-clock keep-alives left out."""
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    vehicle = VehicleRuntime(
        VehicleConfig(
            links=(f"udpout:127.0.0.1:{port}",),
            lockstep=True,
            lockstep_period_s=PERIOD_S,
            spawn=HOVER,
            truth=True,  # PAYLOAD_STATE closes each step; the rest is the nominal estimate
        )
    )
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    seen: list[tuple] = []
    try:
        for k, u in enumerate(commands):
            # Step k's telemetry ends with its PAYLOAD_STATE, stamped k * period.
            while True:
                m = recv(
                    conn,
                    (
                        "PAYLOAD_STATE",
                        "ATTITUDE",
                        "LOCAL_POSITION_NED",
                        "HIGHRES_IMU",
                        "ACTUATOR_OUTPUT_STATUS",
                        "ODOMETRY",
                        "SYS_STATUS",
                        "STATUSTEXT",
                        "COMMAND_ACK",
                    ),
                    5.0,
                )
                assert m is not None, f"no telemetry for step {k}"
                # The payload bytes: exact, and NaN fields compare equal.
                seen.append((m.get_type(), bytes(m.get_payload())))
                if m.get_type() == "COMMAND_ACK":
                    ACK_RESULTS.append(m.result)
                if m.get_type() == "PAYLOAD_STATE":
                    assert m.time_usec == round(k * PERIOD_S * 1e6)
                    break
            if k == offboard_after:
                conn.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
            send_motor(conn, u)
    finally:
        vehicle.stop()
        thread.join(5.0)
        conn.close()
    return seen


def test_two_runs_of_the_same_commands_give_identical_telemetry():
    rng = np.random.default_rng(3)
    n = 400  # 1.6 s of vehicle time
    commands = [list(0.7 + 0.01 * rng.standard_normal(4)) for _ in range(n)]
    first = _fly(commands, offboard_after=300)
    second = _fly(commands, offboard_after=300)
    assert len(first) > n
    assert first == second
    # The offboard switch happened (the ack is part of the compared stream) and the
    # commands drove the rotors.
    assert ACK_RESULTS == [qp.MAV_RESULT_ACCEPTED] * 2  # OFFBOARD accepted in both runs
    kinds = {t for t, _ in first}
    assert {"PAYLOAD_STATE", "ATTITUDE", "SYS_STATUS", "ODOMETRY"} <= kinds
    # its speed is benchmarks/vehicle_lockstep.py's business


def test_lockstep_waits_for_the_command():
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    vehicle = VehicleRuntime(
        VehicleConfig(links=(f"udpout:127.0.0.1:{port}",), lockstep=True, spawn=HOVER, truth=True)
    )
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        first = recv(conn, "PAYLOAD_STATE", 5.0)
        assert first.time_usec == 0
        assert recv(conn, "PAYLOAD_STATE", 0.5) is None  # paused until a command comes
        send_motor(conn, [0.7] * 4)
        nxt = recv(conn, "PAYLOAD_STATE", 5.0)
        assert nxt.time_usec == 4000
    finally:
        vehicle.stop()
        thread.join(5.0)
        conn.close()
