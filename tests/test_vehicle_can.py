"""The vehicle takes motor commands from a CAN bus (DroneCAN esc.RawCommand on python-can's
virtual bus) and publishes esc.Status with the rotor speeds."""

from __future__ import annotations

import threading
import time
import uuid

import numpy as np
import pytest

from quadpayload.bridge.flight.outputs_can import CanMotorOutput
from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.vehicle_support import HOVER, client, drain, free_udp_port, recv, set_mode


def test_can_raw_commands_drive_the_rotors_and_esc_status_reports_them(airframe):
    channel = f"qp-vehicle-{uuid.uuid4().hex[:8]}"
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    vehicle = VehicleRuntime(
        VehicleConfig(
            links=(f"udpout:127.0.0.1:{port}",),
            can_interface="virtual",
            can_channel=channel,
            spawn=HOVER,
        )
    )
    out = CanMotorOutput("virtual", channel, node_id=1, airframe=airframe)
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        assert recv(conn, "HEARTBEAT", 5.0) is not None
        u = np.array([0.72, 0.70, 0.69, 0.70])
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            out.send([0.7] * 4)
            drain(conn, time.monotonic() + 0.02)
        out.send([0.7] * 4)
        assert set_mode(conn, 6).result == qp.MAV_RESULT_ACCEPTED
        for _ in range(10):
            out.send(u)
            drain(conn, time.monotonic() + 0.02)
        # RawCommand int14 resolution: 1/8191.
        m = recv(
            conn, "ACTUATOR_OUTPUT_STATUS", 2.0, lambda m: np.allclose(m.actuator[:4], u, atol=2e-4)
        )
        assert m is not None
        deadline = time.monotonic() + 2.0
        status = None
        while time.monotonic() < deadline:
            status = out.status()
            if status is not None and np.allclose(status, u * airframe.omega_max_rad_s, rtol=0.01):
                break
            time.sleep(0.02)
        assert status == pytest.approx(u * airframe.omega_max_rad_s, rel=0.01)
        assert vehicle.fc.refused_motor_commands == 0
    finally:
        vehicle.stop()
        thread.join(5.0)
        out.close()
        conn.close()
