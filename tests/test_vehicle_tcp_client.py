"""The vehicle's outgoing ``tcp:HOST:PORT`` link: it connects to a server that comes up after it,
serves it both ways, and connects again after the server drops it (docs/vehicle.md, links)."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from quadpayload.sim.vehicle.runtime import VehicleConfig, VehicleRuntime
from quadpayload.sim.wire.dialect import quadpayload as mav
from tests.vehicle_support import HOVER, free_tcp_port

BOUND_S = 30.0  # bounds a broken run; no speed goal


def _accept(server: socket.socket) -> socket.socket:
    server.settimeout(BOUND_S)
    conn, _ = server.accept()
    conn.settimeout(BOUND_S)
    return conn


def _messages(conn: socket.socket, parser, want: str, match=lambda m: True):
    """Read the stream until a ``want`` message that matches; None if the peer closed."""
    deadline = time.monotonic() + BOUND_S
    while time.monotonic() < deadline:
        data = conn.recv(4096)
        if not data:
            return None
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == want and match(m):
                return m
    raise AssertionError(f"no {want} within {BOUND_S} s")


@pytest.fixture
def tcp_vehicle():
    port = free_tcp_port()
    vehicle = VehicleRuntime(
        VehicleConfig(links=(f"tcp:127.0.0.1:{port}",), spawn=HOVER, realism="ideal")
    )
    thread = threading.Thread(target=vehicle.run, daemon=True)
    thread.start()
    try:
        yield vehicle, port
    finally:
        vehicle.stop()
        thread.join(5.0)
        assert not thread.is_alive()


def test_the_tcp_client_link_waits_for_its_server_serves_it_and_reconnects(tcp_vehicle):
    vehicle, port = tcp_vehicle
    # No server yet: the vehicle runs on and keeps trying (here for 0.5 s of its time).
    deadline = time.monotonic() + BOUND_S
    while vehicle.now_s < 0.5:
        assert time.monotonic() < deadline, "the vehicle did not run without its server"
        time.sleep(0.01)
    server = socket.create_server(("127.0.0.1", port))
    try:
        conn = _accept(server)
        parser = mav.MAVLink(None)
        hb = _messages(conn, parser, "HEARTBEAT")
        assert hb.get_srcSystem() == 1 and hb.type == mav.MAV_TYPE_QUADROTOR
        # both ways: a command over the stream gets its ACK over the stream
        gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        conn.sendall(gcs.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_SERVO, 0,
                                             0, 0, 0, 0, 0, 0, 0).pack(gcs))  # fmt: skip
        ack = _messages(conn, parser, "COMMAND_ACK",
                        lambda m: m.command == mav.MAV_CMD_DO_SET_SERVO)  # fmt: skip
        assert ack.result == mav.MAV_RESULT_UNSUPPORTED
        # the server drops the vehicle: it connects again and streams from the start
        conn.close()
        again = _accept(server)
        try:
            parser = mav.MAVLink(None)
            assert _messages(again, parser, "HEARTBEAT") is not None
        finally:
            again.close()
    finally:
        server.close()
