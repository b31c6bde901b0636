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
from tests.vehicle_support import (
    HOVER,
    client,
    drain,
    free_udp_port,
    recv,
    set_mode,
    stream_for_vehicle_time,
)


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
        stream_for_vehicle_time(conn, vehicle, 1.5, send=lambda: out.send([0.7] * 4))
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


@pytest.mark.parametrize("noise_rpm", [0.0, 300.0])
def test_esc_status_on_can_carries_the_measured_speed(tmp_path, airframe, noise_rpm):
    """esc.Status is the ESC's measurement (SIM_ESC_NOISE), not the physics' exact speed."""
    from dataclasses import replace

    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, read_params, write_params

    pf = read_params(DEFAULT_PARAMS_PATH)
    path = tmp_path / "esc.params"
    write_params(path, replace(pf, params=pf.params.replace(SIM_ESC_NOISE=noise_rpm)))
    channel = f"qp-vehicle-{uuid.uuid4().hex[:8]}"
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    vehicle = VehicleRuntime(VehicleConfig(links=(f"udpout:127.0.0.1:{port}",),
                                           can_interface="virtual", can_channel=channel,
                                           spawn=HOVER, params_path=path))  # fmt: skip
    out = CanMotorOutput("virtual", channel, node_id=1, airframe=airframe)
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    seen = []
    try:
        assert recv(conn, "HEARTBEAT", 5.0) is not None

        def note_status():  # HOLD: the rotors stay near hover
            if (s := out.status()) is not None:
                seen.append(s)

        # 1.5 s of the vehicle's time (its ESCs report on its clock), read every 20 ms
        stream_for_vehicle_time(conn, vehicle, 1.5, send=note_status)
    finally:
        out.close()
        vehicle.stop()
        thread.join(5.0)
        conn.close()
    assert len(seen) > 10
    spread = np.std(np.array(seen) - np.mean(seen, axis=0), axis=0)
    expected = noise_rpm * 2 * np.pi / 60  # rad/s
    # The hold's own speed changes are below 1 rad/s; 300 rpm of noise is 31 rad/s.
    assert spread == pytest.approx([expected] * 4, abs=1.5, rel=0.35)
