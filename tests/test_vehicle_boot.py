"""Cold start: ``quadpayload sim`` on an empty numba cache answers as a booting PX4.

While its physics kernels compile (15-30 s on a quiet 2-core machine), the vehicle sends
HEARTBEAT with MAV_STATE_BOOT, serves parameters and AUTOPILOT_VERSION, and refuses arming
and parameter changes with a STATUSTEXT; then it reports STANDBY and arms. How soon the first
heartbeat comes is benchmarks/cold_start.py's figure, not a test's.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from quadpayload.sim.vehicle.services.boot import ARMING_DENIED_TEXT, PARAM_REFUSED_TEXT
from quadpayload.sim.wire.dialect import mavlink as qp
from tests.bridge_harness import ROOT, cli, free_udp_port
from tests.vehicle_support import client, command, recv

#: A cold compile on a loaded machine takes minutes; this bounds the waits, it is no goal.
BOOT_WAIT_S = 60.0


@contextmanager
def cold_vehicle(tmp_path) -> Iterator[object]:
    """``quadpayload sim`` with an empty NUMBA_CACHE_DIR; yields a pymavlink client."""
    port = free_udp_port()
    conn = client(f"udpin:127.0.0.1:{port}")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    proc = subprocess.Popen(cli("sim", "--link", f"udpout:127.0.0.1:{port}"), cwd=ROOT, env=env,
                            **quiet)  # fmt: skip
    try:
        yield conn
    finally:
        proc.kill()
        proc.wait(timeout=30)
        conn.close()


def test_a_cold_vehicle_boots_serving_parameters_and_refusing_to_arm(tmp_path):
    with cold_vehicle(tmp_path) as conn:
        hb = recv(conn, "HEARTBEAT", BOOT_WAIT_S)
        assert hb is not None, "no heartbeat while compiling"
        assert hb.system_status == qp.MAV_STATE_BOOT
        assert hb.autopilot == qp.MAV_AUTOPILOT_PX4 and hb.type == qp.MAV_TYPE_QUADROTOR
        assert not hb.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED
        # parameters are served ...
        conn.mav.param_request_read_send(1, 1, b"QP_MASS_PAY", -1)
        pv = recv(conn, "PARAM_VALUE", 10.0, lambda m: m.param_id == "QP_MASS_PAY")
        assert pv is not None and pv.param_value == pytest.approx(0.05)
        # ... but not changed: the unchanged value comes back, with the reason
        conn.mav.param_set_send(1, 1, b"QP_MASS_PAY", 0.1, qp.MAV_PARAM_TYPE_REAL32)
        pv = recv(conn, "PARAM_VALUE", 10.0, lambda m: m.param_id == "QP_MASS_PAY")
        assert pv is not None and pv.param_value == pytest.approx(0.05)
        assert recv(conn, "STATUSTEXT", 10.0, lambda m: m.text in PARAM_REFUSED_TEXT) is not None
        # arming is refused, saying why
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=10.0)
        assert ack is not None and ack.result == qp.MAV_RESULT_TEMPORARILY_REJECTED
        text = recv(conn, "STATUSTEXT", 10.0, lambda m: m.text.startswith("Arming denied"))
        assert text is not None and ARMING_DENIED_TEXT.startswith(text.text)
        # what a ground station asks first on connecting is answered
        ack = command(conn, qp.MAV_CMD_REQUEST_MESSAGE, qp.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                      timeout_s=10.0)  # fmt: skip
        assert ack is not None and ack.result == qp.MAV_RESULT_ACCEPTED
        assert recv(conn, "AUTOPILOT_VERSION", 10.0) is not None
        hb = recv(conn, "HEARTBEAT", 10.0)
        assert hb is not None and hb.system_status == qp.MAV_STATE_BOOT, "ready too soon to tell"


@pytest.mark.slow
def test_a_cold_vehicle_becomes_ready_and_arms(tmp_path):
    with cold_vehicle(tmp_path) as conn:
        hb = recv(conn, "HEARTBEAT", BOOT_WAIT_S)
        assert hb is not None and hb.system_status == qp.MAV_STATE_BOOT
        ready = recv(conn, "HEARTBEAT", 600.0, lambda m: m.system_status != qp.MAV_STATE_BOOT)
        assert ready is not None and ready.system_status == qp.MAV_STATE_STANDBY
        ack = command(conn, qp.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=10.0)
        assert ack is not None and ack.result == qp.MAV_RESULT_ACCEPTED
        hb = recv(conn, "HEARTBEAT", 5.0, lambda m: m.base_mode & qp.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None and hb.system_status == qp.MAV_STATE_ACTIVE


def test_the_bridge_waits_for_a_heartbeat_that_is_not_boot():
    import socket

    from quadpayload.bridge.flight import connection as link

    conn = link.open_link("udpin:127.0.0.1:0")
    port = conn.port.getsockname()[1]
    enc = qp.MAVLink(None, 1, 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:

        def heartbeat(status: int) -> None:
            hb = qp.MAVLink_heartbeat_message(
                qp.MAV_TYPE_QUADROTOR, qp.MAV_AUTOPILOT_PX4, 0, 0, status, 3
            )
            sock.sendto(bytes(hb.pack(enc)), ("127.0.0.1", port))

        heartbeat(qp.MAV_STATE_BOOT)
        first = link.wait_heartbeat(conn, timeout_s=5.0)
        assert first.system_status == qp.MAV_STATE_BOOT
        heartbeat(qp.MAV_STATE_BOOT)
        heartbeat(qp.MAV_STATE_STANDBY)
        ready = link.wait_ready(conn, first, timeout_s=5.0)
        assert ready.system_status == qp.MAV_STATE_STANDBY
        assert link.wait_ready(conn, ready, timeout_s=0.0) is ready  # ready already
        heartbeat(qp.MAV_STATE_BOOT)
        with pytest.raises(link.LinkError, match="still starting"):
            link.wait_ready(conn, first, timeout_s=0.3)
    finally:
        sock.close()
        conn.close()
